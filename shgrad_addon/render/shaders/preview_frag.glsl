void main()
{
  frag_colour = shgrad_shade(v_radiance, exposure, srgb_target, output_linear);
}
