/* Receivers in world space; view_projection = projection x view.
 * depth_bias pulls the preview a hair toward the camera (in NDC, scaled by w
 * so it survives the perspective divide) so it wins the depth test against
 * the solid-shaded copy of the same mesh instead of z-fighting with it. */
void main()
{
  v_radiance = radiance;
  gl_Position = view_projection * vec4(pos, 1.0);
  gl_Position.z -= depth_bias * gl_Position.w;
}
