/* Glossy (GGX) reflection from per-vertex SH lighting (shgrad_addon/core/glossy.py
 * derives it; core.glossy.shade is this function's numpy twin).
 *
 *   L_o = diffuse * (1 - (F0_d WA_00 + min(1, 50 F0_d) WB_00))
 *       + max(0, g sum_j sum_lm (F0 WA_jl + F90 WB_jl) L_lm Y_lm(a_j)),
 * g = 1 + F_ms (1 - E) / E the Multiscatter GGX gain, E = WA_00 + WB_00 (1 when F_ms = 0),
 * a_j = lobe j's axis, in the plane of incidence at axis x theta_o + s_j delta from n
 * toward R = reflect(-v, n) (core.glossy.lobe_axes; s_j = SHGRAD_LOBE_SIGN(j)).
 *
 * WA, WB, axis, delta: the lobe table (glossy_table, R32F, row = roughness row * columns +
 * mu column; columns j * order + l = WA_jl, (LOBES + j) * order + l = WB_jl, window folded
 * in; 2 LOBES order = axis, + 1 = delta), read bilinearly at (roughness, n.v) with
 * texelFetch so it matches numpy exactly.
 * glossy_coeffs (RGBA32F, SHGRAD_COEFF_TEXTURE_WIDTH texels a row) holds per
 * glossy vertex: (F0.rgb, roughness), (F90.rgb, F0_d), (F_ms.rgb, 0), then the lighting
 * coefficients channel-major in vec4 quads, then the visibility rows D = T_sh - T_un
 * the same way (core.glossy.pack_texture; zero when unshadowed). The lobe is dimmed by
 * the specular occlusion s = clamp(1 + lum(D.L) / lum(T_un.L), 0, 1), T_un,i =
 * lambda_l / pi Y_i(n) with lambda_l / pi in the table's last row
 * (core.glossy.specular_occlusion).
 * view_origin: (camera position, 1), or (direction toward an orthographic camera, 0),
 * in the same frame as `pos`. Seen from behind (n.v <= 0) only the diffuse part shows. */

vec4 shgrad_coeff_texel(int t)
{
  return texelFetch(glossy_coeffs, ivec2(t % SHGRAD_COEFF_TEXTURE_WIDTH, t / SHGRAD_COEFF_TEXTURE_WIDTH), 0);
}

float shgrad_lobe(int column, int i0, int j0, float tr, float tu)
{
  int r0 = i0 * SHGRAD_GGX_COLUMNS + j0;
  int r1 = r0 + SHGRAD_GGX_COLUMNS;
  float a = texelFetch(glossy_table, ivec2(column, r0), 0).r;
  float b = texelFetch(glossy_table, ivec2(column, r1), 0).r;
  float c = texelFetch(glossy_table, ivec2(column, r0 + 1), 0).r;
  float e = texelFetch(glossy_table, ivec2(column, r1 + 1), 0).r;
  return (1.0 - tr) * (1.0 - tu) * a + tr * (1.0 - tu) * b + (1.0 - tr) * tu * c + tr * tu * e;
}

vec3 shgrad_glossy_radiance(vec3 diffuse, vec3 p, vec3 normal_in, int gidx, int order)
{
  vec3 n = normalize(normal_in);
  vec3 v = normalize(view_origin.xyz - p * view_origin.w);
  float mu = dot(n, v);
  if (mu <= 0.0) {
    return diffuse;
  }
  int nn = order * order;
  int quads = (nn + 3) / 4;
  int base = gidx * (SHGRAD_HEADER_TEXELS + 4 * quads);
  vec4 h0 = shgrad_coeff_texel(base);
  vec4 h1 = shgrad_coeff_texel(base + 1);
  vec4 h2 = shgrad_coeff_texel(base + 2);
  float fr = clamp(h0.w, 0.0, 1.0) * float(SHGRAD_GGX_ROWS - 1);
  float fu = clamp(mu, 0.0, 1.0) * float(SHGRAD_GGX_COLUMNS - 1);
  int i0 = min(int(floor(fr)), SHGRAD_GGX_ROWS - 2);
  int j0 = min(int(floor(fu)), SHGRAD_GGX_COLUMNS - 2);
  float tr = fr - float(i0), tu = fu - float(j0);
  vec3 R = 2.0 * mu * n - v;
  vec3 t = R - mu * n;
  float tl = length(t);
  t = (tl > 1e-7) ? t / tl : vec3(0.0);
  int lobes_b = SHGRAD_GGX_LOBES * order;      /* first WB column */
  float ta = shgrad_lobe(2 * lobes_b, i0, j0, tr, tu) * acos(clamp(mu, -1.0, 1.0));
  float delta = shgrad_lobe(2 * lobes_b + 1, i0, j0, tr, tu);
  float Y[SHGRAD_MAX_GLOSSY_COEFFS];
  float wa[SHGRAD_MAX_GLOSSY_COEFFS];
  float wb[SHGRAD_MAX_GLOSSY_COEFFS];
  for (int i = 0; i < nn; i++) {
    wa[i] = 0.0;
    wb[i] = 0.0;
  }
  /* the lobes' weights times their bases, summed first: the coefficients are read once */
  for (int j = 0; j < SHGRAD_GGX_LOBES; j++) {
    float tj = ta + SHGRAD_LOBE_SIGN(j) * delta;
    shgrad_sh_basis(order, cos(tj) * n + sin(tj) * t, Y);
    for (int l = 0; l < order; l++) {
      float a = shgrad_lobe(j * order + l, i0, j0, tr, tu);
      float b = shgrad_lobe(lobes_b + j * order + l, i0, j0, tr, tu);
      for (int i = l * l; i < (l + 1) * (l + 1); i++) {
        wa[i] += a * Y[i];
        wb[i] += b * Y[i];
      }
    }
  }
  float a0 = shgrad_lobe(0, i0, j0, tr, tu);          /* band 0: the centre lobe's, the albedo */
  float b0 = shgrad_lobe(lobes_b, i0, j0, tr, tu);
  /* the unshadowed diffuse transfer, lambda_l / pi Y_lm(n), for the specular occlusion (Y reused) */
  shgrad_sh_basis(order, n, Y);
  int cosine_row = SHGRAD_GGX_ROWS * SHGRAD_GGX_COLUMNS;
  for (int l = 0; l < order; l++) {
    float lam = texelFetch(glossy_table, ivec2(l, cosine_row), 0).r;
    for (int i = l * l; i < (l + 1) * (l + 1); i++) {
      Y[i] *= lam;
    }
  }
  vec3 sa = vec3(0.0), sb = vec3(0.0), un = vec3(0.0), dv = vec3(0.0);
  for (int q = 0; q < quads; q++) {
    vec4 cr = shgrad_coeff_texel(base + SHGRAD_HEADER_TEXELS + q);
    vec4 cg = shgrad_coeff_texel(base + SHGRAD_HEADER_TEXELS + quads + q);
    vec4 cb = shgrad_coeff_texel(base + SHGRAD_HEADER_TEXELS + 2 * quads + q);
    vec4 cv = shgrad_coeff_texel(base + SHGRAD_HEADER_TEXELS + 3 * quads + q);
    for (int k = 0; k < 4; k++) {
      int i = 4 * q + k;
      if (i < nn) {
        vec3 L = vec3(cr[k], cg[k], cb[k]);
        sa += wa[i] * L;
        sb += wb[i] * L;
        un += Y[i] * L;
        dv += cv[k] * L;
      }
    }
  }
  const vec3 luma = vec3(0.2126, 0.7152, 0.0722);
  float den = dot(un, luma);
  float occlusion = (den > 1e-30) ? clamp((den + dot(dv, luma)) / den, 0.0, 1.0) : 1.0;
  vec3 spec = (h0.rgb * sa + h1.rgb * sb) * occlusion;
  float E = max(a0 + b0, SHGRAD_MIN_ALBEDO);
  spec *= vec3(1.0) + h2.rgb * ((1.0 - E) / E);
  float f0d = h1.w;
  float dim = 1.0 - (f0d * a0 + min(1.0, 50.0 * f0d) * b0);
  return diffuse * dim + max(spec, vec3(0.0));
}
