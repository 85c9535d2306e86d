/*
 * embree_bench: traces the ray files of lls's raybench
 * (crates/lls-core/examples/raybench.rs) with Embree 3, for a side-by-side
 * baseline. See README.md beside this file.
 *
 *   embree_bench SCENE.obj RAYS [-t THREADS] [--robust] [--hits-out FILE]
 *
 * The OBJ is read for positions only (`v` and `f` lines; `v/vt/vn` and
 * negative indices handled, faces fan-triangulated (v0, vi, vi+1), comments
 * and every other statement skipped). The scene is built with
 * RTC_SCENE_FLAG_NONE (RTC_SCENE_FLAG_ROBUST with --robust) and
 * RTC_BUILD_QUALITY_HIGH on a device of THREADS
 * threads (default 1) and the build time printed; then every ray is traced
 * with rtcOccluded1 and with rtcIntersect1 (single rays, incoherent), each
 * the best of 5 runs, printing one JSON line per query as raybench does.
 *
 * A ray file holds 32-byte records of little-endian f32
 * `ox oy oz dx dy dz tmin tmax`; they become Embree's org, dir, tnear, tfar
 * as they are.
 */
#define _POSIX_C_SOURCE 200809L
#include <embree3/rtcore.h>
#include <math.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define RUNS 5
#define CHUNK 4096

static void die(const char *what, const char *detail) {
    fprintf(stderr, "embree_bench: %s%s%s\n", what, detail ? ": " : "", detail ? detail : "");
    exit(1);
}

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static void *grow(void *p, size_t *cap, size_t need, size_t elem) {
    if (need <= *cap) return p;
    size_t c = *cap ? *cap : 1024;
    while (c < need) c *= 2;
    p = realloc(p, c * elem);
    if (!p) die("out of memory", NULL);
    *cap = c;
    return p;
}

static char *read_file(const char *path, size_t *len) {
    FILE *f = fopen(path, "rb");
    if (!f) die("cannot open", path);
    size_t cap = 0, n = 0;
    char *buf = NULL;
    for (;;) {
        buf = grow(buf, &cap, n + (1 << 20) + 1, 1);
        size_t got = fread(buf + n, 1, cap - n - 1, f);
        n += got;
        if (got == 0) break;
    }
    fclose(f);
    buf[n] = 0;
    *len = n;
    return buf;
}

/* Positions and fan triangles of an OBJ file. */
typedef struct {
    float *v;       /* 3 per vertex */
    size_t nv, cap_v;
    uint32_t *tri;  /* 3 per triangle */
    size_t nt, cap_t;
} Mesh;

/* Resolves an OBJ position index (1-based, or negative from the end). */
static long resolve(long idx, size_t nv, int line) {
    long r = idx > 0 ? idx - 1 : (long)nv + idx;
    if (idx == 0 || r < 0) {
        fprintf(stderr, "embree_bench: line %d: bad vertex index %ld\n", line, idx);
        exit(1);
    }
    return r;
}

static void parse_face(Mesh *m, char *s, int line) {
    long first = -1, prev = -1;
    int k = 0;
    for (char *tok = strtok(s, " \t\r"); tok; tok = strtok(NULL, " \t\r"), k++) {
        /* The position index is the part before the first '/'. */
        long r = resolve(strtol(tok, NULL, 10), m->nv, line);
        if (k == 0) {
            first = r;
        } else if (k >= 2) {
            m->tri = grow(m->tri, &m->cap_t, 3 * (m->nt + 1), sizeof *m->tri);
            m->tri[3 * m->nt] = (uint32_t)first;
            m->tri[3 * m->nt + 1] = (uint32_t)prev;
            m->tri[3 * m->nt + 2] = (uint32_t)r;
            m->nt++;
        }
        prev = r;
    }
    if (k < 3) {
        fprintf(stderr, "embree_bench: line %d: face with %d vertices\n", line, k);
        exit(1);
    }
}

static Mesh load_obj(const char *path) {
    Mesh m = {0};
    size_t len;
    char *text = read_file(path, &len);
    int line = 0;
    for (char *s = text; s && *s;) {
        char *end = strchr(s, '\n');
        if (end) *end = 0;
        line++;
        char *hash = strchr(s, '#');
        if (hash) *hash = 0;
        while (*s == ' ' || *s == '\t') s++;
        if (s[0] == 'v' && (s[1] == ' ' || s[1] == '\t')) {
            char *p = s + 2;
            m.v = grow(m.v, &m.cap_v, 3 * (m.nv + 1), sizeof *m.v);
            for (int k = 0; k < 3; k++) {
                char *q;
                m.v[3 * m.nv + k] = strtof(p, &q);
                if (q == p) {
                    fprintf(stderr, "embree_bench: %s:%d: bad vertex\n", path, line);
                    exit(1);
                }
                p = q;
            }
            m.nv++;
        } else if (s[0] == 'f' && (s[1] == ' ' || s[1] == '\t')) {
            parse_face(&m, s + 2, line);
        }
        s = end ? end + 1 : NULL;
    }
    free(text);
    for (size_t i = 0; i < 3 * m.nt; i++)
        if (m.tri[i] >= m.nv) die("a face index is past the last vertex", path);
    return m;
}

typedef struct {
    RTCScene scene;
    const float *rays; /* 8 per ray */
    size_t n;
    int closest;        /* 0: rtcOccluded1, 1: rtcIntersect1 */
    atomic_size_t next; /* next chunk to take */
    atomic_size_t hits;
    float *t_out;       /* optional per-ray results */
    uint32_t *prim_out;
    uint32_t *occ_out;
} Job;

static void trace_range(Job *job, size_t lo, size_t hi, size_t *hits) {
    struct RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    for (size_t i = lo; i < hi; i++) {
        const float *r = job->rays + 8 * i;
        if (!job->closest) {
            struct RTCRay ray = {
                .org_x = r[0], .org_y = r[1], .org_z = r[2], .tnear = r[6],
                .dir_x = r[3], .dir_y = r[4], .dir_z = r[5], .time = 0.0f,
                .tfar = r[7], .mask = 0xFFFFFFFFu, .id = 0, .flags = 0,
            };
            rtcOccluded1(job->scene, &ctx, &ray);
            int occ = ray.tfar == -INFINITY;
            *hits += occ;
            if (job->occ_out) job->occ_out[i] = (uint32_t)occ;
        } else {
            struct RTCRayHit rh = {
                .ray = {
                    .org_x = r[0], .org_y = r[1], .org_z = r[2], .tnear = r[6],
                    .dir_x = r[3], .dir_y = r[4], .dir_z = r[5], .time = 0.0f,
                    .tfar = r[7], .mask = 0xFFFFFFFFu, .id = 0, .flags = 0,
                },
            };
            rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
            rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
            rtcIntersect1(job->scene, &ctx, &rh);
            int hit = rh.hit.geomID != RTC_INVALID_GEOMETRY_ID;
            *hits += hit;
            if (job->t_out) {
                job->t_out[i] = hit ? rh.ray.tfar : INFINITY;
                job->prim_out[i] = hit ? rh.hit.primID : UINT32_MAX;
            }
        }
    }
}

static void *worker(void *arg) {
    Job *job = arg;
    size_t hits = 0;
    for (;;) {
        size_t lo = atomic_fetch_add(&job->next, CHUNK);
        if (lo >= job->n) break;
        size_t hi = lo + CHUNK < job->n ? lo + CHUNK : job->n;
        trace_range(job, lo, hi, &hits);
    }
    atomic_fetch_add(&job->hits, hits);
    return NULL;
}

/* Runs the job on `threads` threads (the calling one included); returns hits. */
static size_t run(Job *job, int threads) {
    atomic_store(&job->next, 0);
    atomic_store(&job->hits, 0);
    if (threads == 1) {
        size_t hits = 0;
        trace_range(job, 0, job->n, &hits);
        return hits;
    }
    pthread_t tid[256];
    for (int k = 1; k < threads; k++)
        if (pthread_create(&tid[k], NULL, worker, job)) die("pthread_create failed", NULL);
    worker(job);
    for (int k = 1; k < threads; k++) pthread_join(tid[k], NULL);
    return atomic_load(&job->hits);
}

static RTCScene build(RTCDevice dev, const Mesh *m, int robust, double *seconds) {
    RTCScene scene = rtcNewScene(dev);
    rtcSetSceneFlags(scene, robust ? RTC_SCENE_FLAG_ROBUST : RTC_SCENE_FLAG_NONE);
    rtcSetSceneBuildQuality(scene, RTC_BUILD_QUALITY_HIGH);
    RTCGeometry g = rtcNewGeometry(dev, RTC_GEOMETRY_TYPE_TRIANGLE);
    rtcSetGeometryBuildQuality(g, RTC_BUILD_QUALITY_HIGH);
    float *vb = rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3,
                                        3 * sizeof(float), m->nv);
    uint32_t *ib = rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3,
                                           3 * sizeof(uint32_t), m->nt);
    if (!vb || !ib) die("cannot allocate the geometry buffers", NULL);
    memcpy(vb, m->v, 3 * sizeof(float) * m->nv);
    memcpy(ib, m->tri, 3 * sizeof(uint32_t) * m->nt);
    double t0 = now();
    rtcCommitGeometry(g);
    rtcAttachGeometry(scene, g);
    rtcReleaseGeometry(g);
    rtcCommitScene(scene);
    *seconds = now() - t0;
    return scene;
}

static void write_hits(const char *path, const Job *job) {
    FILE *f = fopen(path, "wb");
    if (!f) die("cannot write", path);
    for (size_t i = 0; i < job->n; i++) {
        /* little-endian host assumed (x86-64, as the ray files are) */
        fwrite(&job->t_out[i], 4, 1, f);
        fwrite(&job->prim_out[i], 4, 1, f);
        fwrite(&job->occ_out[i], 4, 1, f);
    }
    if (fclose(f)) die("cannot write", path);
}

int main(int argc, char **argv) {
    const char *obj = NULL, *rays_path = NULL, *hits_out = NULL;
    int threads = 1, robust = 0;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "-t") && i + 1 < argc) threads = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--hits-out") && i + 1 < argc) hits_out = argv[++i];
        else if (!strcmp(argv[i], "--robust")) robust = 1;
        else if (!obj) obj = argv[i];
        else if (!rays_path) rays_path = argv[i];
        else die("unexpected argument", argv[i]);
    }
    if (!obj || !rays_path || threads < 1 || threads > 256) {
        fprintf(stderr, "usage: embree_bench SCENE.obj RAYS [-t THREADS] [--robust] [--hits-out FILE]\n");
        return 2;
    }
    Mesh m = load_obj(obj);
    size_t len;
    float *rays = (float *)read_file(rays_path, &len);
    if (len % 32) die("the ray file is not a whole number of 32-byte records", rays_path);

    char config[64];
    snprintf(config, sizeof config, "threads=%d", threads);
    RTCDevice dev = rtcNewDevice(config);
    if (!dev) die("rtcNewDevice failed", NULL);
    double build_s;
    RTCScene scene = build(dev, &m, robust, &build_s);
    printf("{\"build\": \"embree %s (RTC_SCENE_FLAG_%s, RTC_BUILD_QUALITY_HIGH, %d thread%s)\", "
           "\"triangles\": %zu, \"seconds\": %.4f, \"tracer\": \"embree\"}\n",
           RTC_VERSION_STRING, robust ? "ROBUST" : "NONE", threads, threads == 1 ? "" : "s", m.nt,
           build_s);

    Job job = {.scene = scene, .rays = rays, .n = len / 32};
    const char *names[2] = {"occluded", "closest"};
    for (int q = 0; q < 2; q++) {
        job.closest = q;
        size_t hits = 0;
        double best = INFINITY;
        for (int k = 0; k < RUNS; k++) {
            double t0 = now();
            hits = run(&job, threads);
            double s = now() - t0;
            if (s < best) best = s;
        }
        printf("{\"query\": \"%s\", \"rays\": %zu, \"hits\": %zu, \"seconds\": %.6f, "
               "\"mrays_per_s\": %.3f, \"threads\": %d, \"tracer\": \"embree\"}\n",
               names[q], job.n, hits, best, (double)job.n / best / 1e6, threads);
        fflush(stdout);
    }
    if (hits_out) {
        job.t_out = malloc(job.n * sizeof(float));
        job.prim_out = malloc(job.n * sizeof(uint32_t));
        job.occ_out = malloc(job.n * sizeof(uint32_t));
        if (!job.t_out || !job.prim_out || !job.occ_out) die("out of memory", NULL);
        for (int q = 0; q < 2; q++) {
            job.closest = q;
            run(&job, 1);
        }
        write_hits(hits_out, &job);
    }
    rtcReleaseScene(scene);
    rtcReleaseDevice(dev);
    free(rays);
    free(m.v);
    free(m.tri);
    return 0;
}
