// mmgcn.hpp: a header-only C++17 RAII wrapper over the C ABI (mmgcn.h). Handles free
// themselves; a failed call throws mmgcn::Error carrying its status and message. Thread rules
// are the C ABI's: a Model may serve several threads at once, a Segmenter one at a time.
#ifndef MMGCN_HPP
#define MMGCN_HPP

#include <cstddef>
#include <cstdint>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "mmgcn.h"

namespace mmgcn {

/// A failed call: its status and the library's message.
class Error : public std::runtime_error {
 public:
  Error(MmgcnStatus status, const std::string &message)
      : std::runtime_error(message), status_(status) {}
  MmgcnStatus status() const noexcept { return status_; }

 private:
  MmgcnStatus status_;
};

namespace detail {
inline void check(MmgcnStatus status) {
  if (status != MMGCN_STATUS_OK) {
    throw Error(status, std::string(mmgcn_status_name(status)) + ": " + mmgcn_last_error());
  }
}

template <typename T, void (*Free)(T *)>
struct Deleter {
  void operator()(T *p) const noexcept { Free(p); }
};
}  // namespace detail

/// A float32 C-contiguous tensor the caller owns: data and shape, viewed by the C ABI.
struct TensorView {
  const float *data;
  std::size_t len;
  std::vector<std::size_t> shape;

  MmgcnTensor c() const { return MmgcnTensor{data, len, shape.data(), shape.size()}; }
};

/// The options of Model::open (device, threads, kernels, precision, layout).
class Options {
 public:
  Options() {
    MmgcnOptions *raw = nullptr;
    detail::check(mmgcn_options_new(&raw));
    ptr_.reset(raw);
  }
  Options &device(const std::string &d) {
    detail::check(mmgcn_options_set_device(ptr_.get(), d.c_str()));
    return *this;
  }
  Options &threads(std::size_t n) {
    detail::check(mmgcn_options_set_threads(ptr_.get(), n));
    return *this;
  }
  Options &cpu_kernels(const std::string &level) {
    detail::check(mmgcn_options_set_cpu_kernels(ptr_.get(), level.c_str()));
    return *this;
  }
  Options &kernels(const std::string &k) {
    detail::check(mmgcn_options_set_kernels(ptr_.get(), k.c_str()));
    return *this;
  }
  Options &precision(const std::string &p) {
    detail::check(mmgcn_options_set_precision(ptr_.get(), p.c_str()));
    return *this;
  }
  Options &layout(const std::string &name_or_file) {
    detail::check(mmgcn_options_set_layout(ptr_.get(), name_or_file.c_str()));
    return *this;
  }
  const MmgcnOptions *get() const noexcept { return ptr_.get(); }

 private:
  std::unique_ptr<MmgcnOptions, detail::Deleter<MmgcnOptions, mmgcn_options_free>> ptr_;
};

/// Labels of frames start .. start + labels.size(), with scores (frames x classes).
struct Labels {
  std::size_t start = 0;
  std::size_t classes = 0;
  std::vector<std::int64_t> labels;
  std::vector<float> scores;

  static Labels from(const MmgcnLabels &l) {
    Labels out;
    out.start = l.start;
    out.classes = l.classes;
    if (l.len > 0) {
      out.labels.assign(l.labels, l.labels + l.len);
      out.scores.assign(l.scores, l.scores + l.len * l.classes);
    }
    return out;
  }
};

class Segmenter;

/// A checkpoint loaded on an executor.
class Model {
 public:
  static Model open(const std::string &path, const Options *options = nullptr) {
    MmgcnModel *raw = nullptr;
    detail::check(mmgcn_model_open(path.c_str(), options ? options->get() : nullptr, &raw));
    return Model(raw);
  }
  static Model open_bytes(const std::uint8_t *bytes, std::size_t len,
                          const Options *options = nullptr) {
    MmgcnModel *raw = nullptr;
    detail::check(mmgcn_model_open_bytes(bytes, len, options ? options->get() : nullptr, &raw));
    return Model(raw);
  }
  /// The built-in demo checkpoint (a TFGCN trained on generated bimacs scenes).
  static Model demo(const Options *options = nullptr) {
    const std::uint8_t *bytes = nullptr;
    std::size_t len = 0;
    detail::check(mmgcn_demo_weights(&bytes, &len));
    return open_bytes(bytes, len, options);
  }

  std::string kind() const { return text(mmgcn_model_kind); }
  std::string device() const { return text(mmgcn_model_device); }
  std::string layout_json() const { return text(mmgcn_model_layout); }
  std::size_t classes() const { return count(mmgcn_model_classes); }
  std::size_t nodes() const { return count(mmgcn_model_nodes); }
  std::size_t channels() const { return count(mmgcn_model_channels); }
  bool takes_images() const {
    bool b = false;
    detail::check(mmgcn_model_takes_images(ptr_.get(), &b));
    return b;
  }
  std::string class_name(std::size_t i) const {
    const char *s = nullptr;
    detail::check(mmgcn_model_class_name(ptr_.get(), i, &s));
    return s;
  }

  /// motion (N, C, T, V, 1) [+ images (N, 3, Ti, H, W)] -> logits (N, classes, T).
  std::vector<float> forward(const TensorView &motion, const TensorView *images = nullptr) const {
    std::size_t len = 0;
    MmgcnTensor m = motion.c();
    detail::check(mmgcn_model_logits_len(ptr_.get(), m.shape, m.rank, &len));
    std::vector<float> logits(len);
    MmgcnTensor i = images ? images->c() : MmgcnTensor{};
    detail::check(
        mmgcn_model_forward(ptr_.get(), &m, images ? &i : nullptr, logits.data(), logits.size()));
    return logits;
  }

  const MmgcnModel *get() const noexcept { return ptr_.get(); }

 private:
  explicit Model(MmgcnModel *raw) : ptr_(raw) {}
  std::string text(MmgcnStatus (*f)(const MmgcnModel *, const char **)) const {
    const char *s = nullptr;
    detail::check(f(ptr_.get(), &s));
    return s;
  }
  std::size_t count(MmgcnStatus (*f)(const MmgcnModel *, std::size_t *)) const {
    std::size_t n = 0;
    detail::check(f(ptr_.get(), &n));
    return n;
  }
  std::unique_ptr<MmgcnModel, detail::Deleter<MmgcnModel, mmgcn_model_free>> ptr_;
};

/// Frames pushed as they arrive; labels returned as they become final.
class Segmenter {
 public:
  Segmenter(const Model &model, std::size_t window = 120, std::size_t hop = 30) {
    MmgcnSegmenter *raw = nullptr;
    detail::check(mmgcn_segmenter_new(model.get(), window, hop, nullptr, &raw));
    ptr_.reset(raw);
  }
  Segmenter(const Model &model, std::size_t window, std::size_t hop,
            MmgcnProvisional provisional) {
    MmgcnSegmenter *raw = nullptr;
    detail::check(mmgcn_segmenter_new(model.get(), window, hop, &provisional, &raw));
    ptr_.reset(raw);
  }

  /// frames (F, C, V) [+ images (I, 3, H, W)] -> the labels that became final.
  Labels push(const TensorView &frames, const TensorView *images = nullptr) {
    MmgcnTensor f = frames.c();
    MmgcnTensor i = images ? images->c() : MmgcnTensor{};
    MmgcnLabels done{};
    detail::check(mmgcn_segmenter_push(ptr_.get(), &f, images ? &i : nullptr, &done, nullptr));
    return Labels::from(done);
  }
  /// The final and the provisional labels of one push.
  std::pair<Labels, Labels> push_provisional(const TensorView &frames,
                                             const TensorView *images = nullptr) {
    MmgcnTensor f = frames.c();
    MmgcnTensor i = images ? images->c() : MmgcnTensor{};
    MmgcnLabels done{}, provisional{};
    detail::check(
        mmgcn_segmenter_push(ptr_.get(), &f, images ? &i : nullptr, &done, &provisional));
    return {Labels::from(done), Labels::from(provisional)};
  }
  /// Every frame's label not yet returned.
  Labels finish() {
    MmgcnLabels done{};
    detail::check(mmgcn_segmenter_finish(ptr_.get(), &done));
    return Labels::from(done);
  }
  std::size_t latency_frames() const {
    std::size_t n = 0;
    detail::check(mmgcn_segmenter_latency_frames(ptr_.get(), &n));
    return n;
  }

 private:
  std::unique_ptr<MmgcnSegmenter, detail::Deleter<MmgcnSegmenter, mmgcn_segmenter_free>> ptr_;
};

/// The sequences of a file (what `mmgcn scenes` writes), in a model's layout.
class Sequences {
 public:
  Sequences(const std::string &path, const Model &model) {
    MmgcnSequences *raw = nullptr;
    detail::check(mmgcn_sequences_read(path.c_str(), model.get(), &raw));
    ptr_.reset(raw);
  }
  std::size_t size() const {
    std::size_t n = 0;
    detail::check(mmgcn_sequences_count(ptr_.get(), &n));
    return n;
  }
  /// Sequence i's motion (1, C, T, V, 1), a view valid while this object lives.
  TensorView motion(std::size_t i) const {
    MmgcnTensor t{};
    detail::check(mmgcn_sequences_motion(ptr_.get(), i, &t, nullptr));
    return TensorView{t.data, t.len, std::vector<std::size_t>(t.shape, t.shape + t.rank)};
  }
  /// Sequence i's ground truth (empty when the file has none).
  std::vector<std::int64_t> labels(std::size_t i) const {
    const std::int64_t *l = nullptr;
    std::size_t len = 0;
    detail::check(mmgcn_sequences_labels(ptr_.get(), i, &l, &len));
    return std::vector<std::int64_t>(l, l + len);
  }

 private:
  std::unique_ptr<MmgcnSequences, detail::Deleter<MmgcnSequences, mmgcn_sequences_free>> ptr_;
};

/// Runs of equal labels.
inline std::vector<MmgcnSegment> segments(const std::vector<std::int64_t> &labels) {
  std::size_t n = 0;
  detail::check(mmgcn_label_segments(labels.data(), labels.size(), nullptr, 0, &n));
  std::vector<MmgcnSegment> out(n);
  detail::check(mmgcn_label_segments(labels.data(), labels.size(), out.data(), out.size(), &n));
  return out;
}

}  // namespace mmgcn

#endif  // MMGCN_HPP
