// Two images in, matches and stop layer out, through the C++ wrapper (lightglue.hpp).
//
//   c++ -std=c++17 match_pair.cpp $(pkg-config --cflags --libs lightglue) -o match_pair
//   ./match_pair a.jpg b.jpg [EXTRACTOR [MAX_KEYPOINTS [RESIZE]]]
//
// Prints what examples/c/match_pair.c prints: a summary line, then "i0 i1 score" per match.
#include <cstdio>
#include <string>

#include <lightglue.hpp>

int main(int argc, char** argv) {
  if (argc < 3 || argc > 6) {
    std::fprintf(stderr, "usage: %s IMAGE0 IMAGE1 [EXTRACTOR [MAX_KEYPOINTS [RESIZE]]]\n",
                 argv[0]);
    return 2;
  }
  try {
    const std::string name = argc > 3 ? argv[3] : "disk";
    lightglue::ExtractOptions options;
    if (argc > 4) options.with_max_keypoints(std::stoul(argv[4]));
    if (argc > 5) options.with_resize(std::stoul(argv[5]));

    lightglue::Context gpu;
    lightglue::Extractor extractor(gpu, name, options);
    lightglue::Matcher matcher(gpu, name);
    lightglue::Features f0 = extractor.extract_file(argv[1]);
    lightglue::Features f1 = extractor.extract_file(argv[2]);
    lightglue::Matches m = matcher.match(f0, f1);

    std::printf("%zu matches (%zu / %zu keypoints), stop layer %u/%u on %s\n", m.size(),
                f0.size(), f1.size(), m.stop_layer(), lightglue::MatcherOptions().n_layers,
                gpu.adapter().name.c_str());
    auto scores = m.scores();
    std::size_t k = 0;
    for (auto [i0, i1] : m.pairs()) std::printf("%u %u %.4f\n", i0, i1, scores[k++]);
    return 0;
  } catch (const lightglue::Error& e) {
    std::fprintf(stderr, "match_pair: %s: %s\n", e.status_name(), e.what());
    return 1;
  }
}
