/* The PRT preview's shading body. The core has already contracted each
 * vertex's lighting coefficients with its transfer vector (float64 on the
 * CPU), so what reaches the GPU is per-vertex RGB radiance, interpolated
 * linearly across each triangle. Here it becomes a display colour.
 *
 * srgb_target: whether the colour attachment is sRGB-encoded. Blender's
 * viewport overlay buffer is (SRGBA8): the hardware applies the sRGB
 * transfer function on write, so the shader must hand it the clamped,
 * exposed *linear* value, or the curve would be applied twice. A plain
 * (linear) target such as an RGBA32F offscreen or an 8-bit PNG buffer gets
 * the encoded value from the shader.
 *
 * output_linear: the headless renderer's float image (written to EXR, and
 * through the view transform in numpy for PNG) wants scene-linear radiance
 * scaled by 2^exposure, neither clamped nor encoded: it overrides
 * srgb_target. The viewport overlay leaves it 0.
 *
 * Negative radiance is SH ringing (a truncated series of a non-negative
 * function: deep shadows, small bright lights): no renderer produces it, so
 * every output starts from max(radiance, 0), as the glossy lobe's does. */

vec4 shgrad_shade(vec3 vertex_radiance, float exposure, int srgb_target, int output_linear)
{
  vec3 radiance = max(vertex_radiance, vec3(0.0));
  vec3 display = (output_linear != 0) ? radiance * exp2(exposure)
               : (srgb_target != 0)   ? shgrad_exposed(radiance, exposure)
                                      : shgrad_standard_view(radiance, exposure);
  return vec4(display, 1.0);
}
