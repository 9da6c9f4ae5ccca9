/* Real spherical harmonics in shgrad's convention (MATH.md 1: orthonormal, no
 * Condon-Shortley phase, index l*l + l + m), the same recurrence as
 * shgrad_addon/core/basis.py: (x + i y)^m carries the azimuth and the
 * associated Legendre polynomials rise in l for each m. Fills Y[0 .. n*n-1]
 * for a unit direction d, n <= SHGRAD_MAX_GLOSSY_ORDER. float32: the glossy
 * preview's orders (l <= 7) keep the factorial ratios well inside range. */

void shgrad_sh_basis(int n, vec3 d, out float Y[SHGRAD_MAX_GLOSSY_COEFFS])
{
  for (int i = 0; i < SHGRAD_MAX_GLOSSY_COEFFS; i++) {
    Y[i] = 0.0;
  }
  float cm = 1.0, sm = 0.0;    /* Re, Im of (x + i y)^m */
  float pmm = 1.0;             /* (2m - 1)!! */
  for (int m = 0; m < n; m++) {
    if (m > 0) {
      float c = d.x * cm - d.y * sm;
      sm = d.x * sm + d.y * cm;
      cm = c;
      pmm *= float(2 * m - 1);
    }
    float p_prev = 0.0, p_cur = pmm;
    for (int l = m; l < n; l++) {
      if (l > m) {
        float p_next = (float(2 * l - 1) * d.z * p_cur - float(l + m - 1) * p_prev) / float(l - m);
        p_prev = p_cur;
        p_cur = p_next;
      }
      float ratio = 1.0;       /* (l + m)! / (l - m)! */
      for (int j = l - m + 1; j <= l + m; j++) {
        ratio *= float(j);
      }
      float k = sqrt(float(2 * l + 1) / (4.0 * 3.14159265358979 * ratio));
      int idx = l * l + l;
      if (m == 0) {
        Y[idx] = k * p_cur;
      }
      else {
        Y[idx + m] = 1.41421356237310 * k * p_cur * cm;
        Y[idx - m] = 1.41421356237310 * k * p_cur * sm;
      }
    }
  }
}
