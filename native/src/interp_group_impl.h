/*
 * interp_group_impl.h - the grouped coefficient loop's inner parts (see
 * interp_loop_groups in interp_impl.h) for one element type. Included twice by
 * interp_impl.h: float64 (vd, VW lanes) and float32 (vs, VSW lanes, the
 * float32 accumulation over shg_grid_desc.nodes_f32), so that both run the same
 * multiply-adds in the same order per point. No include guard on purpose.
 *
 * The includer defines GROUP_SUFFIX (appended to the names), GROUP_ELEM (the
 * scalar type), GROUP_VEC, GROUP_LANES, GROUP_NC (vectors per chunk), GROUP_WB
 * (the weight array's block dimension) and GROUP_SET1, GROUP_LOADU,
 * GROUP_STOREU, GROUP_FMA; all are undefined at the end.
 */
#define GROUP_CAT2(a, b) a##b
#define GROUP_CAT(a, b) GROUP_CAT2(a, b)
#define GROUP_CHUNK GROUP_CAT(group_chunk, GROUP_SUFFIX)
#define GROUP_POINTS GROUP_CAT(group_points, GROUP_SUFFIX)

/* NC vectors (from v0) of P points of one cell, accumulated in registers over the
 * 8 corners and nb blocks, stored to each point's scratch row (bs elements apart). */
SHG_INLINE void GROUP_CHUNK(const GROUP_ELEM *const corner[8], const GROUP_VEC w[][8][GROUP_WB], int nb, size_t bs,
                            size_t v0, const int P, const int NC, GROUP_ELEM *scratch) {
    GROUP_VEC acc[SHG_GROUP][GROUP_NC];
    for (int q = 0; q < P; q++)
        for (int v = 0; v < NC; v++) acc[q][v] = GROUP_SET1(0.0);
    for (int c = 0; c < 8; c++)
        for (int b = 0; b < nb; b++) {
            const GROUP_ELEM *blk = corner[c] + (size_t)b * bs + v0 * GROUP_LANES;
            for (int v = 0; v < NC; v++) {
                const GROUP_VEC x = GROUP_LOADU(blk + (size_t)v * GROUP_LANES);
                for (int q = 0; q < P; q++) acc[q][v] = GROUP_FMA(w[q][c][b], x, acc[q][v]);
            }
        }
    for (int q = 0; q < P; q++)
        for (int v = 0; v < NC; v++)
            GROUP_STOREU(scratch + (size_t)q * bs + (v0 + (size_t)v) * GROUP_LANES, acc[q][v]);
}

/* P points (1..SHG_GROUP) of one cell: all their vectors (span elements), NC at a time. */
SHG_INLINE void GROUP_POINTS(const GROUP_ELEM *const corner[8], const GROUP_VEC w[][8][GROUP_WB], int nb, size_t bs,
                             const int P, GROUP_ELEM *scratch, size_t span) {
    const size_t nv = span / GROUP_LANES;
    size_t v0 = 0;
    for (; v0 + GROUP_NC <= nv; v0 += GROUP_NC) GROUP_CHUNK(corner, w, nb, bs, v0, P, GROUP_NC, scratch);
    switch (nv - v0) {
    case 0: break;
    case 1: GROUP_CHUNK(corner, w, nb, bs, v0, P, 1, scratch); break;
#if GROUP_NC > 2
    case 2: GROUP_CHUNK(corner, w, nb, bs, v0, P, 2, scratch); break;
    case 3: GROUP_CHUNK(corner, w, nb, bs, v0, P, 3, scratch); break;
    case 4: GROUP_CHUNK(corner, w, nb, bs, v0, P, 4, scratch); break;
    case 5: GROUP_CHUNK(corner, w, nb, bs, v0, P, 5, scratch); break;
#endif
    default: break;
    }
}

#undef GROUP_POINTS
#undef GROUP_CHUNK
#undef GROUP_CAT
#undef GROUP_CAT2
#undef GROUP_SUFFIX
#undef GROUP_ELEM
#undef GROUP_VEC
#undef GROUP_LANES
#undef GROUP_NC
#undef GROUP_WB
#undef GROUP_SET1
#undef GROUP_LOADU
#undef GROUP_STOREU
#undef GROUP_FMA
