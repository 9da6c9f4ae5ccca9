/*
 * probe.c - measures Embree 4's occlusion queries on a scene dumped by
 * bench/bench_occlusion.py, for comparison with shgrad's own tracer.
 *
 * Not part of the extension and never shipped. Embree is not linked: the
 * library is opened at run time (dlopen) from the path given on the command
 * line (build.sh finds the copy inside the venv's bpy wheel) and the few entry
 * points used here are looked up by name (dlsym). The types below are our own
 * declarations of the layouts that Embree's public API documentation
 * describes (RTCRay, RTCRayN packets, enum values); no Embree header is used.
 *
 * Input file (little endian): "SHGOCC01", uint64 n_vertices, n_triangles,
 * n_rays, then float32 vertices[n_vertices][3], uint32 triangles[n][3],
 * float32 origins[n_rays][3], float32 directions[n_rays][3].
 *
 * usage: probe SCENE.bin LIBEMBREE.so [threads=1,2] [repeats=3] [flags=robust|compact|none...]
 * Prints one line per (query width, threads, flags): rays/s (median of the
 * repeats) and how many rays were occluded, then a JSON summary line.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

/* ---- our declarations of the documented API (opaque handles, enums, rays) ---- */
typedef void *dev_t_;    /* RTCDevice */
typedef void *scene_t_;  /* RTCScene */
typedef void *geom_t_;   /* RTCGeometry */

enum { GEOMETRY_TRIANGLE = 0 };                     /* RTC_GEOMETRY_TYPE_TRIANGLE */
enum { BUFFER_INDEX = 0, BUFFER_VERTEX = 1 };       /* RTC_BUFFER_TYPE_* */
enum { FORMAT_UINT3 = 0x5003, FORMAT_FLOAT3 = 0x9003 }; /* RTC_FORMAT_* */
enum { SCENE_FLAG_COMPACT = 1 << 1, SCENE_FLAG_ROBUST = 1 << 2 };
enum { BUILD_QUALITY_MEDIUM = 1, BUILD_QUALITY_HIGH = 2 };
enum { DEVICE_PROPERTY_VERSION = 0 };

/* one ray: origin, tnear, direction, time, tfar, mask, id, flags (16-byte aligned) */
typedef struct ray1 {
    float ox, oy, oz, tnear;
    float dx, dy, dz, time;
    float tfar;
    unsigned mask, id, flags;
} __attribute__((aligned(16))) ray1;

/* packets: the same fields, one array of W lanes each */
#define PACKET(W)                                                                                   \
    typedef struct ray##W {                                                                          \
        float ox[W], oy[W], oz[W], tnear[W], dx[W], dy[W], dz[W], time[W], tfar[W];                  \
        unsigned mask[W], id[W], flags[W];                                                           \
    } __attribute__((aligned(4 * W))) ray##W
PACKET(4);
PACKET(8);
PACKET(16);

typedef dev_t_ (*new_device_fn)(const char *config);
typedef void (*release_device_fn)(dev_t_);
typedef int (*device_error_fn)(dev_t_);
typedef ssize_t (*device_property_fn)(dev_t_, int);
typedef scene_t_ (*new_scene_fn)(dev_t_);
typedef void (*scene_flags_fn)(scene_t_, int);
typedef void (*scene_quality_fn)(scene_t_, int);
typedef geom_t_ (*new_geometry_fn)(dev_t_, int);
typedef void *(*new_buffer_fn)(geom_t_, int type, unsigned slot, int format, size_t stride, size_t count);
typedef void (*handle_fn)(void *);
typedef unsigned (*attach_fn)(scene_t_, geom_t_);
typedef void (*occluded1_fn)(scene_t_, ray1 *, void *args);
typedef void (*occludedN_fn)(const int *valid, scene_t_, void *rays, void *args);

static struct {
    new_device_fn new_device;
    release_device_fn release_device;
    device_error_fn device_error;
    device_property_fn device_property;
    new_scene_fn new_scene;
    scene_flags_fn set_scene_flags;
    scene_quality_fn set_scene_quality;
    new_geometry_fn new_geometry;
    new_buffer_fn new_geometry_buffer;
    handle_fn commit_geometry, release_geometry, commit_scene, release_scene;
    attach_fn attach_geometry;
    occluded1_fn occluded1;
    occludedN_fn occluded4, occluded8, occluded16;
} E;

static void *need(void *lib, const char *name) {
    void *p = dlsym(lib, name);
    if (!p) {
        fprintf(stderr, "probe: %s not found in the library (%s)\n", name, dlerror());
        exit(2);
    }
    return p;
}

static void load_api(const char *path) {
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "probe: cannot open %s: %s\n", path, dlerror());
        exit(2);
    }
    E.new_device = (new_device_fn)need(lib, "rtcNewDevice");
    E.release_device = (release_device_fn)need(lib, "rtcReleaseDevice");
    E.device_error = (device_error_fn)need(lib, "rtcGetDeviceError");
    E.device_property = (device_property_fn)need(lib, "rtcGetDeviceProperty");
    E.new_scene = (new_scene_fn)need(lib, "rtcNewScene");
    E.set_scene_flags = (scene_flags_fn)need(lib, "rtcSetSceneFlags");
    E.set_scene_quality = (scene_quality_fn)need(lib, "rtcSetSceneBuildQuality");
    E.new_geometry = (new_geometry_fn)need(lib, "rtcNewGeometry");
    E.new_geometry_buffer = (new_buffer_fn)need(lib, "rtcSetNewGeometryBuffer");
    E.commit_geometry = (handle_fn)need(lib, "rtcCommitGeometry");
    E.release_geometry = (handle_fn)need(lib, "rtcReleaseGeometry");
    E.attach_geometry = (attach_fn)need(lib, "rtcAttachGeometry");
    E.commit_scene = (handle_fn)need(lib, "rtcCommitScene");
    E.release_scene = (handle_fn)need(lib, "rtcReleaseScene");
    E.occluded1 = (occluded1_fn)need(lib, "rtcOccluded1");
    E.occluded4 = (occludedN_fn)need(lib, "rtcOccluded4");
    E.occluded8 = (occludedN_fn)need(lib, "rtcOccluded8");
    E.occluded16 = (occludedN_fn)need(lib, "rtcOccluded16");
}

/* ---- input ---- */
static uint64_t nv, nt, nr;
static float *verts, *orig, *dirs;
static uint32_t *tris;

static void read_input(const char *path) {
    FILE *f = fopen(path, "rb");
    char magic[8];
    if (!f || fread(magic, 1, 8, f) != 8 || memcmp(magic, "SHGOCC01", 8) != 0) {
        fprintf(stderr, "probe: %s is not a scene dump\n", path);
        exit(2);
    }
    uint64_t h[3];
    if (fread(h, 8, 3, f) != 3) exit(2);
    nv = h[0]; nt = h[1]; nr = h[2];
    verts = malloc(nv * 12);
    tris = malloc(nt * 12);
    orig = malloc(nr * 12);
    dirs = malloc(nr * 12);
    if (fread(verts, 12, nv, f) != nv || fread(tris, 12, nt, f) != nt || fread(orig, 12, nr, f) != nr ||
        fread(dirs, 12, nr, f) != nr) {
        fprintf(stderr, "probe: %s is truncated\n", path);
        exit(2);
    }
    fclose(f);
}

/* ---- timing ---- */
static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + 1e-9 * t.tv_nsec;
}

typedef struct job {
    scene_t_ scene;
    int width;                 /* 1, 4, 8 or 16 */
    volatile long next;        /* next chunk */
    long n_chunks;
    uint8_t *hit;
    double cpu;                /* CPU seconds of the tracing threads, summed */
} job;

static double thread_cpu(void) {
    struct timespec t;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
    return t.tv_sec + 1e-9 * t.tv_nsec;
}

#define CHUNK 1024 /* rays per task: a multiple of 16 */

#define RUN_PACKET(W, FN)                                                                        \
    do {                                                                                         \
        for (uint64_t i = first; i < last; i += W) {                                             \
            ray##W p;                                                                            \
            int valid[W];                                                                        \
            for (int k = 0; k < W; k++) {                                                        \
                const uint64_t r = i + k < last ? i + k : last - 1;                              \
                valid[k] = i + k < last ? -1 : 0;                                                \
                p.ox[k] = orig[3 * r]; p.oy[k] = orig[3 * r + 1]; p.oz[k] = orig[3 * r + 2];     \
                p.dx[k] = dirs[3 * r]; p.dy[k] = dirs[3 * r + 1]; p.dz[k] = dirs[3 * r + 2];     \
                p.tnear[k] = 0.0f; p.tfar[k] = INFINITY; p.time[k] = 0.0f;                       \
                p.mask[k] = 0xffffffffu; p.id[k] = 0; p.flags[k] = 0;                            \
            }                                                                                    \
            FN(valid, j->scene, &p, NULL);                                                       \
            for (int k = 0; k < W && i + k < last; k++) j->hit[i + k] = p.tfar[k] < 0;          \
        }                                                                                        \
    } while (0)

static void trace_chunks(job *j);

static void *worker(void *arg) {
    job *j = arg;
    const double c0 = thread_cpu();
    trace_chunks(j);
    const double used = thread_cpu() - c0;
    static pthread_mutex_t lock = PTHREAD_MUTEX_INITIALIZER;
    pthread_mutex_lock(&lock);
    j->cpu += used;
    pthread_mutex_unlock(&lock);
    return NULL;
}

static void trace_chunks(job *j) {
    for (;;) {
        const long c = __atomic_fetch_add(&j->next, 1, __ATOMIC_RELAXED);
        if (c >= j->n_chunks) return;
        const uint64_t first = (uint64_t)c * CHUNK, last = first + CHUNK < nr ? first + CHUNK : nr;
        if (j->width == 1) {
            for (uint64_t i = first; i < last; i++) {
                ray1 r = {orig[3 * i], orig[3 * i + 1], orig[3 * i + 2], 0.0f,
                          dirs[3 * i], dirs[3 * i + 1], dirs[3 * i + 2], 0.0f,
                          INFINITY, 0xffffffffu, 0, 0};
                E.occluded1(j->scene, &r, NULL);
                j->hit[i] = r.tfar < 0; /* an occluded ray comes back with tfar = -inf */
            }
        } else if (j->width == 4) {
            RUN_PACKET(4, E.occluded4);
        } else if (j->width == 8) {
            RUN_PACKET(8, E.occluded8);
        } else {
            RUN_PACKET(16, E.occluded16);
        }
    }
}

/* wall seconds; *cpu = CPU seconds of the tracing threads */
static double run(scene_t_ scene, int width, int threads, uint8_t *hit, double *cpu) {
    job j = {scene, width, 0, (long)((nr + CHUNK - 1) / CHUNK), hit, 0.0};
    pthread_t th[64];
    const double t0 = now();
    for (int k = 1; k < threads; k++) pthread_create(&th[k], NULL, worker, &j);
    worker(&j);
    for (int k = 1; k < threads; k++) pthread_join(th[k], NULL);
    *cpu = j.cpu;
    return now() - t0;
}

static int cmp_double(const void *a, const void *b) {
    const double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv) {
    if (argc < 3) {
        fprintf(stderr, "usage: %s SCENE.bin LIBEMBREE.so [threads=1,2] [repeats=3] [flags...]\n", argv[0]);
        return 2;
    }
    read_input(argv[1]);
    load_api(argv[2]);
    int thread_list[8], n_thread = 0, repeats = 3;
    const char *tl = argc > 3 ? argv[3] : "1,2";
    for (const char *p = tl; *p && n_thread < 8;) {
        thread_list[n_thread++] = atoi(p);
        while (*p && *p != ',') p++;
        if (*p == ',') p++;
    }
    if (argc > 4) repeats = atoi(argv[4]);
    if (repeats < 1) repeats = 1;
    const char *flag_names[8] = {"robust"};
    int n_flags = 1;
    if (argc > 5) {
        n_flags = 0;
        for (int k = 5; k < argc && n_flags < 8; k++) flag_names[n_flags++] = argv[k];
    }

    /* the device keeps at most this many build threads; tracing threads are ours */
    char config[64];
    int max_threads = 1;
    for (int k = 0; k < n_thread; k++) if (thread_list[k] > max_threads) max_threads = thread_list[k];
    snprintf(config, sizeof config, "threads=%d", max_threads);
    dev_t_ dev = E.new_device(config);
    if (!dev) {
        fprintf(stderr, "probe: rtcNewDevice failed\n");
        return 2;
    }
    const long version = (long)E.device_property(dev, DEVICE_PROPERTY_VERSION);
    printf("embree version %ld.%ld.%ld, %llu triangles, %llu rays\n", version / 10000, version / 100 % 100,
           version % 100, (unsigned long long)nt, (unsigned long long)nr);
    uint8_t *hit = malloc(nr);
    char buf[8192];
    size_t len = 0;
    buf[0] = 0;
    for (int fi = 0; fi < n_flags; fi++) {
        int flags = 0;
        if (strstr(flag_names[fi], "robust")) flags |= SCENE_FLAG_ROBUST;
        if (strstr(flag_names[fi], "compact")) flags |= SCENE_FLAG_COMPACT;
        scene_t_ scene = E.new_scene(dev);
        E.set_scene_flags(scene, flags);
        E.set_scene_quality(scene, BUILD_QUALITY_HIGH);
        geom_t_ g = E.new_geometry(dev, GEOMETRY_TRIANGLE);
        float *vb = E.new_geometry_buffer(g, BUFFER_VERTEX, 0, FORMAT_FLOAT3, 12, nv);
        uint32_t *ib = E.new_geometry_buffer(g, BUFFER_INDEX, 0, FORMAT_UINT3, 12, nt);
        if (!vb || !ib) {
            fprintf(stderr, "probe: buffer allocation failed (error %d)\n", E.device_error(dev));
            return 2;
        }
        memcpy(vb, verts, nv * 12);
        memcpy(ib, tris, nt * 12);
        E.commit_geometry(g);
        E.attach_geometry(scene, g);
        E.release_geometry(g);
        const double t0 = now();
        E.commit_scene(scene);
        const double t_build = now() - t0;
        if (E.device_error(dev)) {
            fprintf(stderr, "probe: scene commit failed (error %d)\n", E.device_error(dev));
            return 2;
        }
        fprintf(stderr, "embree build (%s, high quality, %d build threads): %.2f s\n", flag_names[fi], max_threads,
                t_build);
        const int widths[4] = {1, 4, 8, 16};
        for (int wi = 0; wi < 4; wi++)
            for (int ti = 0; ti < n_thread; ti++) {
                double t[32], tc[32], cpu;
                run(scene, widths[wi], thread_list[ti], hit, &cpu); /* warm-up */
                const int nrep = repeats < 32 ? repeats : 32;
                for (int r = 0; r < nrep; r++) t[r] = run(scene, widths[wi], thread_list[ti], hit, &tc[r]);
                qsort(t, (size_t)nrep, sizeof(double), cmp_double);
                qsort(tc, (size_t)nrep, sizeof(double), cmp_double);
                const double sec = t[nrep / 2], cpu_sec = tc[nrep / 2];
                uint64_t n_hit = 0;
                for (uint64_t i = 0; i < nr; i++) n_hit += hit[i];
                /* checksum of the hit pattern, to compare with shgrad's answers */
                uint64_t h = 1469598103934665603ull;
                for (uint64_t i = 0; i < nr; i++) h = (h ^ hit[i]) * 1099511628211ull;
                printf("embree rtcOccluded%d %s, %d thread%s: %.2f M rays/s wall, %.2f M rays per CPU-second "
                       "(%llu occluded)\n", widths[wi], flag_names[fi], thread_list[ti], thread_list[ti] > 1 ? "s" : "",
                       nr / sec / 1e6, nr / cpu_sec / 1e6, (unsigned long long)n_hit);
                len += (size_t)snprintf(buf + len, sizeof buf - len,
                                        "%s{\"query\": \"rtcOccluded%d\", \"flags\": \"%s\", \"threads\": %d, "
                                        "\"rays_per_s\": %.0f, \"rays_per_cpu_s\": %.0f, \"occluded\": %llu, \"build_s\": %.3f, \"hash\": \"%016llx\"}",
                                        len ? ", " : "", widths[wi], flag_names[fi], thread_list[ti], nr / sec,
                                        nr / cpu_sec, (unsigned long long)n_hit, t_build, (unsigned long long)h);
            }
        E.release_scene(scene);
    }
    printf("JSON {\"version\": \"%ld.%ld.%ld\", \"rays\": %llu, \"results\": [%s]}\n", version / 10000,
           version / 100 % 100, version % 100, (unsigned long long)nr, buf);
    E.release_device(dev);
    free(hit);
    return 0;
}
