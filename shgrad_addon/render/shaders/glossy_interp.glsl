/* The glossy receivers' lighting coefficients, interpolated on the GPU from the grid's
 * nodes (core.glossy.draw_nodes makes the inputs; PreviewBake.glossy_coefficients is the
 * float64 reference the tests hold it to), with the rest of the texture the glossy draw
 * reads. One invocation writes one texel of one glossy row's record in
 * glossy_coeffs_out, the texture the glossy draw reads, laid out as pack_texture lays it:
 * a header texel or a visibility quad, copied from glossy_statics, or a coefficient texel,
 * four coefficients of one channel, interpolated. So a light edit uploads the nodes (a few
 * MB) instead of the per-vertex texture (hundreds of MB), the CPU does no per-vertex work,
 * and the host never holds that texture.
 *
 * The interpolation is the native one (MATH.md 4.3), in float32:
 *   value(x) = sum over the 8 corners c, blocks b < glossy_blocks of w_cb(t) node_c,b,
 * blocks: value, d/dx, d/dy, d/dz (hermite), then the cross terms (hermite_fd); trilinear:
 * the value with hat weights. Corner c = 4i + 2j + k sits at cell + (i, j, k).
 *
 * Inputs, all RGBA32F, SHGRAD_COEFF_TEXTURE_WIDTH texels a row, texel t at (t % W, t / W):
 *   glossy_points: per glossy row g, (t.xyz, cell): local coordinates in the cell, the
 *     cell's row in glossy_cells (per bake);
 *   glossy_cells: per cell three texels: corner node slots 0-3, 4-7, then (first
 *     correction row or -1, first glossy row of the cell, 0, 0) (per edit: the stiff cells
 *     move with the lights);
 *   glossy_nodes: node s, block b, texel k at s * glossy_blocks * R + b * R + k, R = 3 quads
 *     (per edit);
 *   glossy_corrections: the stiff cells' exact-minus-interpolated coefficients, R texels per
 *     row, rows of a corrected cell consecutive from its first correction row (per edit);
 *   glossy_statics: per glossy row its SHGRAD_HEADER_TEXELS header texels, then its quads
 *     visibility quads (per bake).
 * glossy_rows: G; glossy_order: N; grid_spacing: the cell size (derivative weights). */

vec4 shgrad_interp_texel(sampler2D s, int t)
{
  return texelFetch(s, ivec2(t % SHGRAD_COEFF_TEXTURE_WIDTH, t / SHGRAD_COEFF_TEXTURE_WIDTH), 0);
}

void main()
{
  int quads = (glossy_order * glossy_order + 3) / 4;
  int per_row = 3 * quads;                                /* coefficient texels of a record */
  int record = SHGRAD_HEADER_TEXELS + 4 * quads;          /* texels of a record */
  int id = int(gl_GlobalInvocationID.x)
           + int(gl_GlobalInvocationID.y) * int(gl_NumWorkGroups.x * gl_WorkGroupSize.x);
  if (id >= glossy_rows * record) {
    return;
  }
  int g = id / record;
  int r = id - g * record;
  ivec2 dst = ivec2(id % SHGRAD_COEFF_TEXTURE_WIDTH, id / SHGRAD_COEFF_TEXTURE_WIDTH);
  int k = r - SHGRAD_HEADER_TEXELS;
  if (k < 0 || k >= per_row) {   /* a header texel or a visibility quad: per bake, copied */
    int s = g * (SHGRAD_HEADER_TEXELS + quads) + (k < 0 ? r : r - per_row);
    imageStore(glossy_coeffs_out, dst, shgrad_interp_texel(glossy_statics, s));
    return;
  }
  vec4 point = shgrad_interp_texel(glossy_points, g);
  int cell = int(point.w);
  vec4 slots_lo = shgrad_interp_texel(glossy_cells, 3 * cell);
  vec4 slots_hi = shgrad_interp_texel(glossy_cells, 3 * cell + 1);
  vec4 fix = shgrad_interp_texel(glossy_cells, 3 * cell + 2);
  vec3 t = point.xyz;
  vec3 v0, v1, d0, d1;   /* per axis: value weights at corners 0 / 1, derivative weights x spacing */
  if (glossy_blocks == 1) {
    v0 = 1.0 - t;
    v1 = t;
    d0 = d1 = vec3(0.0);
  }
  else {
    vec3 t2 = t * t, t3 = t2 * t;
    v0 = 2.0 * t3 - 3.0 * t2 + 1.0;
    v1 = 3.0 * t2 - 2.0 * t3;
    d0 = grid_spacing * (t3 - 2.0 * t2 + t);
    d1 = grid_spacing * (t3 - t2);
  }
  int node_texels = glossy_blocks * per_row;
  vec4 acc = vec4(0.0);
  for (int c = 0; c < 8; c++) {
    bvec3 hi = bvec3((c & 4) != 0, (c & 2) != 0, (c & 1) != 0);
    vec3 v = mix(v0, v1, hi), d = mix(d0, d1, hi);
    float slot = (c < 4) ? slots_lo[c] : slots_hi[c - 4];
    int base = int(slot) * node_texels + k;
    acc += (v.x * v.y * v.z) * shgrad_interp_texel(glossy_nodes, base);
    if (glossy_blocks > 1) {
      acc += (d.x * v.y * v.z) * shgrad_interp_texel(glossy_nodes, base + per_row);
      acc += (v.x * d.y * v.z) * shgrad_interp_texel(glossy_nodes, base + 2 * per_row);
      acc += (v.x * v.y * d.z) * shgrad_interp_texel(glossy_nodes, base + 3 * per_row);
    }
    if (glossy_blocks > 4) {
      acc += (d.x * d.y * v.z) * shgrad_interp_texel(glossy_nodes, base + 4 * per_row);
      acc += (d.x * v.y * d.z) * shgrad_interp_texel(glossy_nodes, base + 5 * per_row);
      acc += (v.x * d.y * d.z) * shgrad_interp_texel(glossy_nodes, base + 6 * per_row);
      acc += (d.x * d.y * d.z) * shgrad_interp_texel(glossy_nodes, base + 7 * per_row);
    }
  }
  int first_fix = int(fix.x);
  if (first_fix >= 0) {
    acc += shgrad_interp_texel(glossy_corrections, (first_fix + g - int(fix.y)) * per_row + k);
  }
  imageStore(glossy_coeffs_out, dst, acc);
}
