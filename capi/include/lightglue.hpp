/*
 * lightglue.hpp: the C++17 face of lightglue.h (header only). RAII owners of the C handles
 * (move-only; the destructor frees), lightglue::Error (a std::runtime_error carrying the
 * status and lg_last_error()'s message) thrown by every call that fails, and span-like
 * views (lightglue::View<T>) of the arrays the library holds, valid while their owner lives.
 *
 *     lightglue::Context gpu;                                   // the default adapter
 *     lightglue::Extractor disk(gpu, "disk");                   // weights from the cache
 *     lightglue::Matcher matcher(gpu, "disk");                  // disk_lightglue
 *     auto f0 = disk.extract_file("a.jpg"), f1 = disk.extract_file("b.jpg");
 *     lightglue::Matches m = matcher.match(f0, f1);
 *     for (auto [i, j] : m.pairs()) { ... }                     // m.stop_layer(), m.scores()
 *
 * Thread safety is the C API's (lightglue.h): every object may be shared between threads;
 * matching on one Matcher from several threads runs side by side.
 */
#ifndef LIGHTGLUE_HPP
#define LIGHTGLUE_HPP

#include <cstddef>
#include <cstdint>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "lightglue.h"

namespace lightglue {

/// A failed call: its status (LG_INVALID_INPUT, LG_NO_ADAPTER, ...) and the library's
/// message.
class Error : public std::runtime_error {
 public:
  Error(LgStatus status, const std::string& message)
      : std::runtime_error(message), status_(status) {}
  /// Why the call failed.
  LgStatus status() const noexcept { return status_; }
  /// The status's name, "LG_INVALID_INPUT", ...
  const char* status_name() const noexcept { return lg_status_name(status_); }

 private:
  LgStatus status_;
};

namespace detail {
/// Throws the thread's last error unless `status` is LG_OK.
inline void check(LgStatus status) {
  if (status != LG_OK) throw Error(status, lg_last_error());
}
/// A pointer for `c_str`-taking calls: NULL for an empty string ("use the default").
inline const char* or_null(const std::string& s) { return s.empty() ? nullptr : s.c_str(); }
/// Frees a handle with its lg_*_free.
template <class T, LgStatus (*Free)(T*)>
struct Deleter {
  void operator()(T* p) const noexcept { Free(p); }
};
template <class T, LgStatus (*Free)(T*)>
using Owned = std::unique_ptr<T, Deleter<T, Free>>;
/// The handle `call(&out)` makes, owned; throws if it fails (then *out is NULL: no leak).
template <class T, LgStatus (*Free)(T*), class Call>
Owned<T, Free> make(Call&& call) {
  T* raw = nullptr;
  check(call(&raw));
  return Owned<T, Free>(raw);
}
}  // namespace detail

/// A read-only view of `size()` values owned by the library (std::span-like), valid while
/// the object it came from lives.
template <class T>
class View {
 public:
  View() = default;
  View(const T* data, std::size_t size) : data_(size ? data : nullptr), size_(size) {}
  const T* data() const noexcept { return data_; }
  std::size_t size() const noexcept { return size_; }
  bool empty() const noexcept { return size_ == 0; }
  const T* begin() const noexcept { return data_; }
  const T* end() const noexcept { return data_ + size_; }
  const T& operator[](std::size_t i) const noexcept { return data_[i]; }
  /// A copy that outlives the owner.
  std::vector<T> to_vector() const { return std::vector<T>(begin(), end()); }

 private:
  const T* data_ = nullptr;
  std::size_t size_ = 0;
};

/// A match: index in image 0, index in image 1 (the layout of two uint32_t).
struct Pair {
  std::uint32_t i0;
  std::uint32_t i1;
};
/// A keypoint (x, y) in pixels (the layout of two floats).
struct Keypoint {
  float x;
  float y;
};
static_assert(sizeof(Pair) == 2 * sizeof(std::uint32_t), "Pair is two uint32_t");
static_assert(sizeof(Keypoint) == 2 * sizeof(float), "Keypoint is two floats");

/// The adapter a context runs on.
struct AdapterInfo {
  std::string name;
  std::string driver;
  std::string backend;
  std::string device_type;
  bool is_cpu = false;
};

/// A GPU device and queue.
class Context {
 public:
  /// The default adapter (WGPU_BACKEND and WGPU_ADAPTER_NAME honoured).
  Context() : h_(detail::make<LgContext, lg_context_free>(lg_context_new)) {}
  /// An adapter of `backend` ("vulkan", "metal", "dx12", "gl"; "" for any) whose name
  /// contains `adapter_name` ("" for wgpu's choice).
  Context(const std::string& backend, const std::string& adapter_name)
      : h_(detail::make<LgContext, lg_context_free>([&](LgContext** out) {
          return lg_context_new_with(detail::or_null(backend), detail::or_null(adapter_name),
                                     out);
        })) {}
  /// The adapter's name, driver, backend and type.
  AdapterInfo adapter() const {
    LgAdapterInfo a{};
    detail::check(lg_context_adapter(get(), &a));
    return {a.name, a.driver, a.backend, a.device_type, a.is_cpu};
  }
  /// The C handle, owned by this object.
  const LgContext* get() const noexcept { return h_.get(); }

 private:
  detail::Owned<LgContext, lg_context_free> h_;
};

/// How an extractor extracts: lg_extract_options_default()'s values, changed field by field.
struct ExtractOptions : LgExtractOptions {
  ExtractOptions() : LgExtractOptions(lg_extract_options_default()) {}
  /// Keypoints kept at most (0: all).
  ExtractOptions& with_max_keypoints(std::uint32_t n) { max_keypoints = n; return *this; }
  /// Long side after resizing (0: the image's size).
  ExtractOptions& with_resize(std::uint32_t side) { resize = side; return *this; }
  /// Keypoints need a score above `t` (instead of the extractor's default).
  ExtractOptions& with_detection_threshold(float t) {
    detection_threshold = t;
    use_detection_threshold = true;
    return *this;
  }
};

/// How a matcher matches: lg_matcher_options_default()'s values (the official settings).
struct MatcherOptions : LgMatcherOptions {
  MatcherOptions() : LgMatcherOptions(lg_matcher_options_default()) {}
  MatcherOptions& with_depth_confidence(float a) { depth_confidence = a; return *this; }
  MatcherOptions& with_width_confidence(float c) { width_confidence = c; return *this; }
  MatcherOptions& with_filter_threshold(float t) { filter_threshold = t; return *this; }
  MatcherOptions& with_n_layers(std::uint32_t n) { n_layers = n; return *this; }
  /// LG_KERNELS_AUTO, LG_KERNELS_TILED or LG_KERNELS_PER_POINT.
  MatcherOptions& with_kernels(std::uint32_t k) { kernels = k; return *this; }
  /// LG_PRECISION_F32 or LG_PRECISION_F16.
  MatcherOptions& with_precision(std::uint32_t p) { precision = p; return *this; }
};

/// One image's features held by the library (an extraction's result, or a copy).
class Features {
 public:
  /// A copy of the caller's arrays (a view over them is enough to match: `match` takes an
  /// LgFeatureView too).
  static Features copy(const LgFeatureView& view) {
    return Features(detail::make<LgFeatures, lg_features_free>(
        [&](LgFeatures** out) { return lg_features_copy(&view, out); }));
  }
  /// The arrays, read in place (valid while this object lives).
  LgFeatureView view() const {
    LgFeatureView v{};
    detail::check(lg_features_view(get(), &v));
    return v;
  }
  std::size_t size() const { return view().count; }
  std::size_t descriptor_dim() const { return view().descriptor_dim; }
  /// (width, height) in pixels.
  std::pair<float, float> image_size() const {
    auto v = view();
    return {v.width, v.height};
  }
  View<Keypoint> keypoints() const {
    auto v = view();
    return {reinterpret_cast<const Keypoint*>(v.keypoints), v.count};
  }
  /// Row-major, size() × descriptor_dim().
  View<float> descriptors() const {
    auto v = view();
    return {v.descriptors, v.count * v.descriptor_dim};
  }
  View<float> scores() const {
    auto v = view();
    return {v.scores, v.scores ? v.count : 0};
  }
  /// The C handle, owned by this object.
  const LgFeatures* get() const noexcept { return h_.get(); }
  operator LgFeatureView() const { return view(); }

 private:
  friend class Extractor;
  explicit Features(detail::Owned<LgFeatures, lg_features_free> h) : h_(std::move(h)) {}
  detail::Owned<LgFeatures, lg_features_free> h_;
};

/// An extractor ("disk", "aliked-n16", "aliked-n16rot", "aliked-n32") on a context's GPU.
/// It keeps the device alive: the Context may go first.
class Extractor {
 public:
  /// Weights from `weights_dir`, or ("") the weights cache, fetched on first use.
  Extractor(const Context& context, const std::string& name,
            const ExtractOptions& options = ExtractOptions(), const std::string& weights_dir = "")
      : h_(detail::make<LgExtractor, lg_extractor_free>([&](LgExtractor** out) {
          return lg_extractor_new(context.get(), name.c_str(), detail::or_null(weights_dir),
                                  &options, out);
        })) {}
  /// A JPEG or PNG, upright by its EXIF orientation.
  Features extract_file(const std::string& path) const {
    return wrap([&](LgFeatures** out) { return lg_extract_file(get(), path.c_str(), out); });
  }
  /// RGB bytes, rows `stride` bytes apart (0: packed).
  Features extract_rgb8(const std::uint8_t* pixels, std::uint32_t width, std::uint32_t height,
                        std::size_t stride = 0) const {
    return wrap([&](LgFeatures** out) {
      return lg_extract_rgb8(get(), pixels, width, height, stride, out);
    });
  }
  /// Grey bytes, rows `stride` bytes apart (0: packed).
  Features extract_gray8(const std::uint8_t* pixels, std::uint32_t width, std::uint32_t height,
                         std::size_t stride = 0) const {
    return wrap([&](LgFeatures** out) {
      return lg_extract_gray8(get(), pixels, width, height, stride, out);
    });
  }
  std::string name() const { return lg_extractor_name(get()); }
  /// The C handle, owned by this object.
  const LgExtractor* get() const noexcept { return h_.get(); }

 private:
  template <class Call>
  static Features wrap(Call&& call) {
    return Features(detail::make<LgFeatures, lg_features_free>(call));
  }
  detail::Owned<LgExtractor, lg_extractor_free> h_;
};

/// One pair's matches, read in place while this object lives.
class Matches {
 public:
  /// The arrays, read in place.
  LgMatchesView view() const {
    LgMatchesView v{};
    detail::check(lg_matches_view(get(), &v));
    return v;
  }
  std::size_t size() const { return view().count; }
  /// (index in image 0, index in image 1), by increasing index in image 0.
  View<Pair> pairs() const {
    auto v = view();
    return {reinterpret_cast<const Pair*>(v.pairs), v.count};
  }
  View<float> scores() const {
    auto v = view();
    return {v.scores, v.count};
  }
  /// Layers run (fewer than the matcher's with early exit).
  std::uint32_t stop_layer() const { return view().stop_layer; }
  /// Per keypoint of image 0 (1): its match or -1.
  View<std::int32_t> matches0() const { auto v = view(); return {v.matches0, v.count0}; }
  View<std::int32_t> matches1() const { auto v = view(); return {v.matches1, v.count1}; }
  /// Per keypoint of image 0 (1): the layers it took part in before it was pruned.
  View<std::uint32_t> prune0() const { auto v = view(); return {v.prune0, v.count0}; }
  View<std::uint32_t> prune1() const { auto v = view(); return {v.prune1, v.count1}; }
  /// The C handle, owned by this object.
  const LgMatches* get() const noexcept { return h_.get(); }

 private:
  friend class Matcher;
  explicit Matches(LgMatches* raw) : h_(raw) {}
  detail::Owned<LgMatches, lg_matches_free> h_;
};

/// The LightGlue trained for an extractor's descriptors ("disk": disk_lightglue, the ALIKED
/// models: aliked_lightglue). Share it between threads freely.
class Matcher {
 public:
  /// Weights from `weights_dir`, or ("") the weights cache, fetched on first use.
  Matcher(const Context& context, const std::string& extractor_name,
          const MatcherOptions& options = MatcherOptions(), const std::string& weights_dir = "")
      : h_(detail::make<LgMatcher, lg_matcher_free>([&](LgMatcher** out) {
          return lg_matcher_new(context.get(), extractor_name.c_str(),
                                detail::or_null(weights_dir), &options, out);
        })) {}
  /// Matches two images' features (read in place).
  Matches match(const LgFeatureView& f0, const LgFeatureView& f1) const {
    LgMatches* raw = nullptr;
    detail::check(lg_match(get(), &f0, &f1, &raw));
    return Matches(raw);
  }
  /// Matches pairs (f0[i], f1[i]) as one batch; throws the first failed pair's error (the
  /// other pairs' results are freed).
  std::vector<Matches> match_batch(const std::vector<LgFeatureView>& f0,
                                   const std::vector<LgFeatureView>& f1) const {
    if (f0.size() != f1.size())
      throw Error(LG_INVALID_INPUT, "match_batch: as many features1 as features0 are needed");
    std::vector<LgMatches*> raw(f0.size(), nullptr);
    LgStatus status = lg_match_batch(get(), f0.data(), f1.data(), f0.size(), raw.data(), nullptr);
    return adopt(raw, status);
  }
  /// Matches `query` against each candidate.
  std::vector<Matches> match_one_to_many(const LgFeatureView& query,
                                         const std::vector<LgFeatureView>& candidates) const {
    std::vector<LgMatches*> raw(candidates.size(), nullptr);
    LgStatus status =
        lg_match_one_to_many(get(), &query, candidates.data(), candidates.size(), raw.data());
    return adopt(raw, status);
  }
  /// The C handle, owned by this object.
  const LgMatcher* get() const noexcept { return h_.get(); }

 private:
  static std::vector<Matches> adopt(const std::vector<LgMatches*>& raw, LgStatus status) {
    std::vector<Matches> out;
    out.reserve(raw.size());
    for (LgMatches* r : raw) out.push_back(Matches(r));  // owned now, freed if we throw
    detail::check(status);
    return out;
  }
  detail::Owned<LgMatcher, lg_matcher_free> h_;
};

}  // namespace lightglue

#endif  // LIGHTGLUE_HPP
