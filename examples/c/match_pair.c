/* Two images in, matches and stop layer out, through the C ABI (lightglue.h).
 *
 *   cc match_pair.c $(pkg-config --cflags --libs lightglue) -o match_pair
 *   ./match_pair a.jpg b.jpg [EXTRACTOR [MAX_KEYPOINTS [RESIZE]]]
 *
 * Prints "N matches (K0 / K1 keypoints), stop layer S/9 on ADAPTER", then one line per
 * match: "i0 i1 score". The defaults are the `lightglue match` command's: disk, 2048
 * keypoints, 1024 px. */
#include <stdio.h>
#include <stdlib.h>

#include <lightglue.h>

int main(int argc, char **argv) {
    if (argc < 3 || argc > 6) {
        fprintf(stderr, "usage: %s IMAGE0 IMAGE1 [EXTRACTOR [MAX_KEYPOINTS [RESIZE]]]\n", argv[0]);
        return 2;
    }
    const char *name = argc > 3 ? argv[3] : "disk";
    LgExtractOptions options = lg_extract_options_default();
    if (argc > 4) options.max_keypoints = (uint32_t)strtoul(argv[4], NULL, 10);
    if (argc > 5) options.resize = (uint32_t)strtoul(argv[5], NULL, 10);

    LgContext *gpu = NULL;
    LgExtractor *extractor = NULL;
    LgMatcher *matcher = NULL;
    LgFeatures *f0 = NULL, *f1 = NULL;
    LgMatches *matches = NULL;
    LgAdapterInfo adapter;
    LgFeatureView v0, v1;
    LgMatchesView m;
    LgMatcherOptions matching = lg_matcher_options_default();
    int status = 1;

#define TRY(call)                                                                     \
    if ((call) != LG_OK) {                                                            \
        fprintf(stderr, "match_pair: %s: %s\n", #call, lg_last_error());              \
        goto done;                                                                    \
    }
    TRY(lg_context_new(&gpu));
    TRY(lg_context_adapter(gpu, &adapter));
    TRY(lg_extractor_new(gpu, name, NULL, &options, &extractor));
    TRY(lg_matcher_new(gpu, name, NULL, &matching, &matcher));
    TRY(lg_extract_file(extractor, argv[1], &f0));
    TRY(lg_extract_file(extractor, argv[2], &f1));
    TRY(lg_features_view(f0, &v0));
    TRY(lg_features_view(f1, &v1));
    TRY(lg_match(matcher, &v0, &v1, &matches));
    TRY(lg_matches_view(matches, &m));

    printf("%zu matches (%zu / %zu keypoints), stop layer %u/%u on %s\n", m.count, v0.count,
           v1.count, m.stop_layer, matching.n_layers, adapter.name);
    for (size_t k = 0; k < m.count; k++)
        printf("%u %u %.4f\n", m.pairs[2 * k], m.pairs[2 * k + 1], m.scores[k]);
    status = 0;
done:
    lg_matches_free(matches);
    lg_features_free(f1);
    lg_features_free(f0);
    lg_matcher_free(matcher);
    lg_extractor_free(extractor);
    lg_context_free(gpu);
    return status;
}
