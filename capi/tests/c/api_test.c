/* The C side of capi/tests/c_api.rs, built with AddressSanitizer (no leak, no invalid
 * access may be reported) and run once:
 *
 *   api_test DIR NAME...
 *
 * DIR holds NAME.kpts0, NAME.desc0, NAME.kpts1, NAME.desc1 and NAME.size (raw float32:
 * a fixture's inputs, written by the Rust test). For each NAME it matches the pair with the
 * official settings and writes NAME.out (stop layer, matches0/1, prune0/1, pairs and
 * scores) for the Rust test to compare with the official outputs; then it checks bad
 * inputs, strides and 4 threads matching on one matcher. Prints "ok: ..." per check and
 * exits 0 when all passed. */
#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "lightglue.h"

static int failures = 0;

#define CHECK(cond, ...)                                            \
    do {                                                            \
        if (!(cond)) {                                              \
            fprintf(stderr, "FAILED %s:%d: ", __FILE__, __LINE__);  \
            fprintf(stderr, __VA_ARGS__);                           \
            fprintf(stderr, " (last error: %s)\n", lg_last_error()); \
            failures++;                                             \
        }                                                           \
    } while (0)

/* `call` returns `want`, with a message when it fails. */
#define EXPECT(want, call)                                                              \
    do {                                                                                \
        LgStatus got_ = (call);                                                         \
        CHECK(got_ == (want), "%s: %s, expected %s", #call, lg_status_name(got_),       \
              lg_status_name(want));                                                    \
        if (got_ == (want) && (want) != LG_OK) {                                        \
            CHECK(strlen(lg_last_error()) > 0, "%s: no message", #call);                \
            printf("ok: %s -> %s: %s\n", #call, lg_status_name(got_), lg_last_error()); \
        }                                                                               \
    } while (0)

/* A file's bytes (NULL if unreadable); *len its size. Freed by the caller. */
static void *read_all(const char *dir, const char *name, const char *ext, size_t *len) {
    char path[4096];
    snprintf(path, sizeof path, "%s/%s.%s", dir, name, ext);
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    void *buf = malloc(n > 0 ? (size_t)n : 1);
    *len = fread(buf, 1, (size_t)n, f);
    fclose(f);
    return buf;
}

/* A fixture's two feature sets, in the caller's own arrays. */
typedef struct {
    float *kpts[2], *desc[2], *size;
    LgFeatureView view[2];
} Pair;

static int load_pair(const char *dir, const char *name, Pair *p) {
    size_t nk[2], nd[2], ns;
    const char *k[2] = {"kpts0", "kpts1"}, *d[2] = {"desc0", "desc1"};
    p->size = read_all(dir, name, "size", &ns);
    for (int i = 0; i < 2; i++) {
        p->kpts[i] = read_all(dir, name, k[i], &nk[i]);
        p->desc[i] = read_all(dir, name, d[i], &nd[i]);
        if (!p->kpts[i] || !p->desc[i] || !p->size || ns != 4 * sizeof(float)) return 0;
        size_t count = nk[i] / (2 * sizeof(float));
        LgFeatureView v = {p->kpts[i], p->desc[i], NULL, NULL, count,
                           count ? nd[i] / sizeof(float) / count : 0,
                           p->size[2 * i], p->size[2 * i + 1]};
        p->view[i] = v;
    }
    return 1;
}

static void free_pair(Pair *p) {
    for (int i = 0; i < 2; i++) {
        free(p->kpts[i]);
        free(p->desc[i]);
    }
    free(p->size);
}

static void write_result(const char *dir, const char *name, const LgMatchesView *m) {
    char path[4096];
    snprintf(path, sizeof path, "%s/%s.out", dir, name);
    FILE *f = fopen(path, "w");
    fprintf(f, "stop %u\nm0", m->stop_layer);
    for (size_t i = 0; i < m->count0; i++) fprintf(f, " %d", m->matches0[i]);
    fprintf(f, "\nm1");
    for (size_t i = 0; i < m->count1; i++) fprintf(f, " %d", m->matches1[i]);
    fprintf(f, "\np0");
    for (size_t i = 0; i < m->count0; i++) fprintf(f, " %u", m->prune0[i]);
    fprintf(f, "\np1");
    for (size_t i = 0; i < m->count1; i++) fprintf(f, " %u", m->prune1[i]);
    fprintf(f, "\n");
    for (size_t k = 0; k < m->count; k++)
        fprintf(f, "pair %u %u %.9g\n", m->pairs[2 * k], m->pairs[2 * k + 1], m->scores[k]);
    fclose(f);
}

/* Whether two results are the same: pairs, scores, stop layer, pruning. */
static int same(const LgMatchesView *a, const LgMatchesView *b) {
    return a->count == b->count && a->stop_layer == b->stop_layer && a->count0 == b->count0 &&
           a->count1 == b->count1 &&
           (a->count == 0 || (!memcmp(a->pairs, b->pairs, 2 * a->count * sizeof(uint32_t)) &&
                              !memcmp(a->scores, b->scores, a->count * sizeof(float)))) &&
           !memcmp(a->prune0, b->prune0, a->count0 * sizeof(uint32_t)) &&
           !memcmp(a->prune1, b->prune1, a->count1 * sizeof(uint32_t));
}

/* ---- 4 threads, one matcher ---- */

typedef struct {
    const LgMatcher *matcher;
    const Pair *pair;
    const LgMatchesView *alone;
    int agreed, rounds;
} Job;

static void *match_thread(void *arg) {
    Job *job = arg;
    for (int r = 0; r < job->rounds; r++) {
        LgMatches *m = NULL;
        LgMatchesView v;
        if (lg_match(job->matcher, &job->pair->view[0], &job->pair->view[1], &m) == LG_OK &&
            lg_matches_view(m, &v) == LG_OK && same(&v, job->alone))
            job->agreed++;
        else
            fprintf(stderr, "thread: %s\n", lg_last_error());
        lg_matches_free(m);
    }
    return NULL;
}

static void threads(const LgMatcher *matcher, Pair *pairs, LgMatchesView *alone, int n_pairs) {
    pthread_t t[4];
    Job jobs[4];
    for (int i = 0; i < 4; i++) {
        Job j = {matcher, &pairs[i % n_pairs], &alone[i % n_pairs], 0, 2};
        jobs[i] = j;
        CHECK(pthread_create(&t[i], NULL, match_thread, &jobs[i]) == 0, "pthread_create");
    }
    for (int i = 0; i < 4; i++) {
        pthread_join(t[i], NULL);
        CHECK(jobs[i].agreed == jobs[i].rounds, "thread %d: %d of %d results as alone", i,
              jobs[i].agreed, jobs[i].rounds);
    }
    printf("ok: 4 threads x 2 matches on one matcher, each as alone\n");
}

/* ---- bad inputs ---- */

static void bad_inputs(const LgContext *gpu, const LgMatcher *matcher, const Pair *p,
                       const LgMatchesView *alone, const char *dir) {
    LgContext *c = NULL;
    LgMatcher *m = NULL;
    LgExtractor *e = NULL;
    LgMatches *r = NULL;
    LgFeatures *f = NULL;
    LgFeatureView v0 = p->view[0], v;

    /* Arguments of the constructors. */
    EXPECT(LG_INVALID_INPUT, lg_context_new(NULL));
    EXPECT(LG_INVALID_INPUT, lg_context_new_with("quantum", NULL, &c));
    CHECK(c == NULL, "out is NULL after a failure");
    EXPECT(LG_NO_ADAPTER, lg_context_new_with(NULL, "no such adapter", &c));
    EXPECT(LG_INVALID_INPUT, lg_matcher_new(gpu, "superglue", NULL, NULL, &m));
    /* Released on GitHub only: a folder without the file names it (nothing downloaded). */
    EXPECT(LG_WEIGHTS_UNAVAILABLE, lg_matcher_new(gpu, "sift", "/nonexistent", NULL, &m));
    EXPECT(LG_WEIGHTS_UNAVAILABLE, lg_extractor_new(gpu, "superpoint", "/nonexistent", NULL, &e));
    EXPECT(LG_INVALID_INPUT, lg_matcher_new(gpu, "aliked-t16", NULL, NULL, &m));
    EXPECT(LG_INVALID_INPUT, lg_matcher_new(gpu, NULL, NULL, NULL, &m));
    EXPECT(LG_INVALID_INPUT, lg_matcher_new(NULL, "disk", NULL, NULL, &m));
    EXPECT(LG_WEIGHTS_UNAVAILABLE, lg_matcher_new(gpu, "disk", "/nonexistent", NULL, &m));
    EXPECT(LG_WEIGHTS_UNAVAILABLE, lg_extractor_new(gpu, "disk", dir, NULL, &e));
    EXPECT(LG_INVALID_INPUT, lg_extractor_new(gpu, "sift", NULL, NULL, &e));
    LgMatcherOptions o = lg_matcher_options_default();
    o.n_layers = 0;
    EXPECT(LG_INVALID_INPUT, lg_matcher_new(gpu, "disk", NULL, &o, &m));
    o = lg_matcher_options_default();
    o.kernels = 7;
    EXPECT(LG_INVALID_INPUT, lg_matcher_new(gpu, "disk", NULL, &o, &m));
    o = lg_matcher_options_default();
    o.filter_threshold = NAN;
    EXPECT(LG_INVALID_INPUT, lg_matcher_new(gpu, "disk", NULL, &o, &m));
    LgExtractOptions eo = lg_extract_options_default();
    eo.use_detection_threshold = true;
    eo.detection_threshold = INFINITY;
    EXPECT(LG_INVALID_INPUT, lg_extractor_new(gpu, "disk", NULL, &eo, &e));
    CHECK(m == NULL && e == NULL, "outs are NULL after failures");

    /* Features. */
    EXPECT(LG_INVALID_INPUT, lg_match(NULL, &p->view[0], &p->view[1], &r));
    EXPECT(LG_INVALID_INPUT, lg_match(matcher, NULL, &p->view[1], &r));
    EXPECT(LG_INVALID_INPUT, lg_match(matcher, &p->view[0], &p->view[1], NULL));
    v = v0;
    v.keypoints = NULL;
    EXPECT(LG_INVALID_INPUT, lg_match(matcher, &v, &p->view[1], &r));
    v = v0;
    v.descriptors = (const float *)((const char *)v0.descriptors + 1);
    EXPECT(LG_INVALID_INPUT, lg_match(matcher, &v, &p->view[1], &r));
    v = v0;
    v.count = SIZE_MAX / 4;
    EXPECT(LG_INVALID_INPUT, lg_match(matcher, &v, &p->view[1], &r));
    v = v0;
    v.descriptor_dim = 64;
    v.count = v0.count;
    EXPECT(LG_INVALID_INPUT, lg_match(matcher, &v, &p->view[1], &r));
    v = v0;
    v.width = 0;
    EXPECT(LG_INVALID_INPUT, lg_match(matcher, &v, &p->view[1], &r));
    v = v0;
    v.height = NAN;
    EXPECT(LG_INVALID_INPUT, lg_match(matcher, &v, &p->view[1], &r));
    float *nan_kpts = malloc(2 * v0.count * sizeof(float));
    memcpy(nan_kpts, v0.keypoints, 2 * v0.count * sizeof(float));
    nan_kpts[3] = NAN;
    v = v0;
    v.keypoints = nan_kpts;
    EXPECT(LG_INVALID_INPUT, lg_match(matcher, &v, &p->view[1], &r));
    float *nan_desc = malloc(v0.count * v0.descriptor_dim * sizeof(float));
    memcpy(nan_desc, v0.descriptors, v0.count * v0.descriptor_dim * sizeof(float));
    nan_desc[5 * v0.descriptor_dim + 7] = NAN;
    v = v0;
    v.descriptors = nan_desc;
    EXPECT(LG_INVALID_INPUT, lg_match(matcher, &v, &p->view[1], &r));
    CHECK(r == NULL, "out is NULL after failures");

    /* A batch with one bad pair: the others are matched. */
    LgFeatureView b0[3] = {p->view[0], v, p->view[0]}, b1[3] = {p->view[1], p->view[1], p->view[1]};
    LgMatches *out[3] = {NULL, NULL, NULL};
    LgStatus st[3];
    EXPECT(LG_INVALID_INPUT, lg_match_batch(matcher, b0, b1, 3, out, st));
    CHECK(strstr(lg_last_error(), "pair 1") != NULL, "the message names the pair");
    CHECK(st[0] == LG_OK && st[1] == LG_INVALID_INPUT && st[2] == LG_OK, "per-pair statuses");
    CHECK(out[0] && !out[1] && out[2], "results of the good pairs only");
    LgMatchesView a, b;
    CHECK(lg_matches_view(out[0], &a) == LG_OK && lg_matches_view(out[2], &b) == LG_OK &&
              same(&a, alone) && same(&b, alone), "the good pairs of a batch as alone");
    for (int i = 0; i < 3; i++) lg_matches_free(out[i]);
    /* One against many: each candidate as alone. */
    LgFeatureView many[2] = {p->view[1], p->view[1]};
    EXPECT(LG_OK, lg_match_one_to_many(matcher, &p->view[0], many, 2, out));
    for (int i = 0; i < 2; i++) {
        CHECK(out[i] && lg_matches_view(out[i], &a) == LG_OK && same(&a, alone),
              "one to many: candidate %d as alone", i);
        lg_matches_free(out[i]);
        out[i] = NULL;
    }
    printf("ok: a batch and one against many give each pair as alone\n");
    /* One against many, with one bad candidate: refused whole. */
    EXPECT(LG_INVALID_INPUT, lg_match_one_to_many(matcher, &p->view[0], b0, 3, out));
    CHECK(!out[0] && !out[1] && !out[2], "no results after a refusal");
    free(nan_kpts);
    free(nan_desc);

    /* Handles: freed, freed twice, foreign, of the wrong kind. */
    EXPECT(LG_OK, lg_features_copy(&p->view[0], &f));
    EXPECT(LG_OK, lg_features_view(f, &v));
    CHECK(v.count == v0.count && v.keypoints != v0.keypoints &&
              !memcmp(v.keypoints, v0.keypoints, 2 * v.count * sizeof(float)),
          "a copy holds the same keypoints");
    EXPECT(LG_INVALID_INPUT, lg_match(matcher, &v, &p->view[1], (LgMatches **)NULL));
    EXPECT(LG_INVALID_INPUT, lg_matches_view((const LgMatches *)f, &b));
    CHECK(strstr(lg_last_error(), "LgFeatures where an LgMatches") != NULL, "names both kinds");
    EXPECT(LG_OK, lg_features_free(f));
    EXPECT(LG_INVALID_INPUT, lg_features_view(f, &v));
    EXPECT(LG_INVALID_INPUT, lg_features_free(f));
    EXPECT(LG_OK, lg_features_free(NULL));
    int local = 0;
    EXPECT(LG_INVALID_INPUT, lg_match((const LgMatcher *)&local, &p->view[0], &p->view[1], &r));
    EXPECT(LG_INVALID_INPUT, lg_context_adapter(gpu, NULL));
    CHECK(lg_extractor_name((const LgExtractor *)gpu) == NULL, "a context is no extractor");
    CHECK(!strcmp(lg_status_name(LG_TOO_LARGE), "LG_TOO_LARGE") &&
              !strcmp(lg_status_name(99), "LG_UNKNOWN_STATUS"),
          "status names");
}

/* ---- extraction: strides, grey, files ---- */

static void extraction(const LgContext *gpu, const char *dir, const char *name) {
    LgExtractor *e = NULL;
    LgExtractOptions o = lg_extract_options_default();
    o.max_keypoints = 128;
    o.resize = 0; /* as it is: resizing would upsample it to 1024 px */
    EXPECT(LG_OK, lg_extractor_new(gpu, "disk", NULL, &o, &e));
    CHECK(e && !strcmp(lg_extractor_name(e), "disk"), "the extractor's name");
    enum { W = 96, H = 80, PAD = 13 };
    uint8_t *grey = malloc(W * H), *grey_padded = calloc((W + PAD) * H, 1);
    uint8_t *rgb_padded = calloc((3 * W + PAD) * H, 1);
    for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++) {
            uint8_t g = (uint8_t)(((x / 8 + y / 8) % 2) * 160 + (x * y) % 61);
            grey[y * W + x] = g;
            grey_padded[y * (W + PAD) + x] = g;
            for (int c = 0; c < 3; c++) rgb_padded[y * (3 * W + PAD) + 3 * x + c] = g;
        }
    LgFeatures *a = NULL, *b = NULL, *c = NULL;
    EXPECT(LG_OK, lg_extract_gray8(e, grey, W, H, 0, &a));
    EXPECT(LG_OK, lg_extract_gray8(e, grey_padded, W, H, W + PAD, &b));
    EXPECT(LG_OK, lg_extract_rgb8(e, rgb_padded, W, H, 3 * W + PAD, &c));
    LgFeatureView va, vb, vc;
    if (a && b && c && lg_features_view(a, &va) == LG_OK && lg_features_view(b, &vb) == LG_OK &&
        lg_features_view(c, &vc) == LG_OK) {
        CHECK(va.count > 0 && va.count <= 128 && va.descriptor_dim == 128 && va.width == W &&
                  va.height == H && va.scores, "%zu keypoints of a %dx%d image", va.count, W, H);
        CHECK(vb.count == va.count && vc.count == va.count &&
                  !memcmp(va.keypoints, vb.keypoints, 2 * va.count * sizeof(float)) &&
                  !memcmp(va.keypoints, vc.keypoints, 2 * va.count * sizeof(float)) &&
                  !memcmp(va.descriptors, vc.descriptors, 128 * va.count * sizeof(float)),
              "packed grey, padded grey and padded RGB give the same features");
        printf("ok: %zu keypoints from grey and RGB, packed and padded rows\n", va.count);
    }
    lg_features_free(a);
    lg_features_free(b);
    lg_features_free(c);
    LgFeatures *f = NULL;
    EXPECT(LG_INVALID_INPUT, lg_extract_gray8(e, NULL, W, H, 0, &f));
    EXPECT(LG_INVALID_INPUT, lg_extract_gray8(e, grey, 0, H, 0, &f));
    EXPECT(LG_INVALID_INPUT, lg_extract_rgb8(e, rgb_padded, W, H, 3 * W - 1, &f));
    EXPECT(LG_INVALID_INPUT, lg_extract_file(e, "/nonexistent.jpg", &f));
    char path[4096];
    snprintf(path, sizeof path, "%s/%s.size", dir, name); /* not an image */
    EXPECT(LG_INVALID_INPUT, lg_extract_file(e, path, &f));
    EXPECT(LG_INVALID_INPUT, lg_extract_file(e, NULL, &f));
    CHECK(f == NULL, "out is NULL after failures");
    free(grey);
    free(grey_padded);
    free(rgb_padded);
    EXPECT(LG_OK, lg_extractor_free(e));
}

int main(int argc, char **argv) {
    if (argc < 3) {
        fprintf(stderr, "usage: %s DIR NAME...\n", argv[0]);
        return 2;
    }
    setvbuf(stdout, NULL, _IOLBF, 0);
    const char *dir = argv[1];
    int n = argc - 2;
    LgContext *gpu = NULL;
    LgMatcher *matcher = NULL;
    if (lg_context_new(&gpu) != LG_OK || lg_matcher_new(gpu, "disk", NULL, NULL, &matcher) != LG_OK) {
        fprintf(stderr, "FAILED: %s\n", lg_last_error());
        return 1;
    }
    LgAdapterInfo info;
    if (lg_context_adapter(gpu, &info) == LG_OK)
        printf("adapter: %s (%s, %s), driver: %s\n", info.name, info.backend, info.device_type,
               info.driver);

    Pair *pairs = calloc((size_t)n, sizeof(Pair));
    LgMatches **alone = calloc((size_t)n, sizeof(LgMatches *));
    LgMatchesView *views = calloc((size_t)n, sizeof(LgMatchesView));
    for (int i = 0; i < n; i++) {
        const char *name = argv[2 + i];
        CHECK(load_pair(dir, name, &pairs[i]), "%s: cannot read its arrays", name);
        EXPECT(LG_OK, lg_match(matcher, &pairs[i].view[0], &pairs[i].view[1], &alone[i]));
        if (alone[i] && lg_matches_view(alone[i], &views[i]) == LG_OK) {
            write_result(dir, name, &views[i]);
            printf("ok: %s: %zu matches, stop layer %u\n", name, views[i].count,
                   views[i].stop_layer);
        }
    }
    if (!failures) {
        bad_inputs(gpu, matcher, &pairs[0], &views[0], dir);
        extraction(gpu, dir, argv[2]);
        threads(matcher, pairs, views, n);
        /* The context can go before what was made on it. */
        EXPECT(LG_OK, lg_context_free(gpu));
        LgMatches *again = NULL;
        LgMatchesView v;
        EXPECT(LG_OK, lg_match(matcher, &pairs[0].view[0], &pairs[0].view[1], &again));
        CHECK(again && lg_matches_view(again, &v) == LG_OK && same(&v, &views[0]),
              "matching after the context was freed");
        lg_matches_free(again);
        gpu = NULL;
    }
    for (int i = 0; i < n; i++) {
        lg_matches_free(alone[i]);
        free_pair(&pairs[i]);
    }
    free(pairs);
    free(alone);
    free(views);
    lg_matcher_free(matcher);
    lg_context_free(gpu);
    /* Every handle made was freed (LeakSanitizer cannot tell: live handles are reachable). */
    CHECK(lg_live_handles() == 0, "%zu handles left", lg_live_handles());
    printf("%d failures\n", failures);
    return failures ? 1 : 0;
}
