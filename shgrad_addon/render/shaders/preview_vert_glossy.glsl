/* The preview's vertex stage with glossy receivers (see preview_vert.glsl for
 * the transform and depth_bias): a vertex with gloss_index >= 0 adds its GGX
 * lobe, evaluated here per vertex against its lighting coefficients
 * (glossy_shade.glsl), to its diffuse radiance; every other vertex passes its
 * radiance through as the diffuse-only shader does. */
void main()
{
  v_radiance = (glossy_order > 0 && gloss_index >= 0)
               ? shgrad_glossy_radiance(radiance, pos, normal, gloss_index, glossy_order)
               : radiance;
  gl_Position = view_projection * vec4(pos, 1.0);
  gl_Position.z -= depth_bias * gl_Position.w;
}
