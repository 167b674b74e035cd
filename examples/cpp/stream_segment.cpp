// Streams a recording through the segmenter frame chunk by frame chunk, as a camera or a
// ROS 2 node would deliver it, with the header-only RAII wrapper mmgcn.hpp, and prints the
// segments as their labels become final.
//
//   mmgcn scenes --demo --sequences scenes/
//   ./stream_segment scenes/demo.json [DEVICE] [--chunk FRAMES] [--scores OUT.f32]
//
// --chunk is how many frames each push brings (7 by default); --scores writes every frame's
// final scores (T x classes, float32, native byte order) to OUT.f32.
#include <cstdio>
#include <algorithm>
#include <cstring>
#include <fstream>
#include <iostream>
#include <string>
#include <vector>

#include <mmgcn.hpp>

int main(int argc, char **argv) {
  std::string scene, device = "auto", scores_out;
  std::size_t chunk = 7;
  for (int i = 1; i < argc; i++) {
    std::string a = argv[i];
    if (a == "--chunk" && i + 1 < argc) {
      chunk = std::stoul(argv[++i]);
    } else if (a == "--scores" && i + 1 < argc) {
      scores_out = argv[++i];
    } else if (scene.empty()) {
      scene = a;
    } else {
      device = a;
    }
  }
  if (scene.empty() || chunk == 0) {
    std::cerr << "usage: " << argv[0] << " SCENE [DEVICE] [--chunk FRAMES] [--scores OUT.f32]\n";
    return 2;
  }
  try {
    mmgcn::Options options;
    options.device(device);
    mmgcn::Model model = mmgcn::Model::demo(&options);
    mmgcn::Sequences file(scene, model);
    mmgcn::TensorView motion = file.motion(0);  // (1, C, T, V, 1)
    const std::size_t c = motion.shape[1], t = motion.shape[2], v = motion.shape[3];
    std::cout << model.kind() << " on " << model.device() << ": " << t << " frames in chunks of "
              << chunk << "\n";

    mmgcn::Segmenter segmenter(model);  // windows of 120 frames every 30
    std::vector<std::int64_t> labels;
    std::vector<float> scores;
    auto keep = [&](const mmgcn::Labels &done) {
      labels.insert(labels.end(), done.labels.begin(), done.labels.end());
      scores.insert(scores.end(), done.scores.begin(), done.scores.end());
      if (!done.labels.empty()) {
        std::cout << "  frames " << done.start << " .. " << done.start + done.labels.size()
                  << " final\n";
      }
    };
    // (C, T, V) -> chunks of (F, C, V): the frame-major order a stream delivers.
    std::vector<float> frames;
    for (std::size_t start = 0; start < t; start += chunk) {
      const std::size_t f = std::min(chunk, t - start);
      frames.assign(f * c * v, 0.0f);
      for (std::size_t k = 0; k < f; k++)
        for (std::size_t ch = 0; ch < c; ch++)
          for (std::size_t n = 0; n < v; n++)
            frames[(k * c + ch) * v + n] = motion.data[(ch * t + start + k) * v + n];
      keep(segmenter.push(mmgcn::TensorView{frames.data(), frames.size(), {f, c, v}}));
    }
    keep(segmenter.finish());

    for (const MmgcnSegment &s : mmgcn::segments(labels)) {
      std::printf("  %5zu .. %5zu  %s\n", s.start, s.end,
                  model.class_name(static_cast<std::size_t>(s.label)).c_str());
    }
    if (!scores_out.empty()) {
      std::ofstream out(scores_out, std::ios::binary);
      out.write(reinterpret_cast<const char *>(scores.data()),
                static_cast<std::streamsize>(scores.size() * sizeof(float)));
      if (!out) {
        std::cerr << "could not write " << scores_out << "\n";
        return 1;
      }
    }
  } catch (const mmgcn::Error &e) {
    std::cerr << "error: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
