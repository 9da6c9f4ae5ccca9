/* Blender's "Standard" view transform for an sRGB display: scale scene-linear
 * radiance by 2^exposure (exposure in stops, as in Render Properties > Color
 * Management), clamp to the displayable [0, 1], then apply the piecewise sRGB
 * transfer function (IEC 61966-2-1). Shared by the viewport overlay and the
 * headless renderer so both show the same pixels; the numpy twin is
 * shgrad_addon.render.image_io.standard_view_transform. */

vec3 shgrad_exposed(vec3 linear_rgb, float exposure)
{
  return clamp(linear_rgb * exp2(exposure), 0.0, 1.0);
}

vec3 shgrad_srgb_oetf(vec3 x)
{
  /* x is already clamped to [0, 1], so pow() never sees a negative base. */
  vec3 curve = 1.055 * pow(x, vec3(1.0 / 2.4)) - 0.055;
  vec3 toe = 12.92 * x;
  return mix(curve, toe, lessThanEqual(x, vec3(0.0031308)));
}

vec3 shgrad_standard_view(vec3 linear_rgb, float exposure)
{
  return shgrad_srgb_oetf(shgrad_exposed(linear_rgb, exposure));
}
