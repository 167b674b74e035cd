/*
 * The C ABI's error paths, from C: each bad call must return its status, leave a message
 * for the thread, write no out-pointer, and leave the handles usable. Run by
 * capi/tests/examples.rs, natively and under valgrind (no leak, no invalid access).
 *   error_paths DIR   (DIR: a writable folder for the truncated checkpoint)
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <mmgcn.h>

static int failures = 0;

/* Expects `got` to be `want` with a message containing `needle`. */
static void expect(const char *what, MmgcnStatus got, MmgcnStatus want, const char *needle) {
  const char *msg = mmgcn_last_error();
  if (got != want) {
    fprintf(stderr, "FAIL %s: status %s, expected %s (%s)\n", what, mmgcn_status_name(got),
            mmgcn_status_name(want), msg);
    failures++;
  } else if (want != MMGCN_STATUS_OK && (!msg || !strstr(msg, needle))) {
    fprintf(stderr, "FAIL %s: message \"%s\" lacks \"%s\"\n", what, msg ? msg : "(null)", needle);
    failures++;
  } else {
    printf("ok   %s%s%s\n", what, want == MMGCN_STATUS_OK ? "" : ": ",
           want == MMGCN_STATUS_OK ? "" : msg);
  }
}

int main(int argc, char **argv) {
  if (argc != 2) {
    fprintf(stderr, "usage: %s DIR\n", argv[0]);
    return 2;
  }
  MmgcnOptions *options = NULL;
  MmgcnModel *model = NULL, *untouched = (MmgcnModel *)0x1;
  MmgcnSegmenter *seg = NULL;
  const uint8_t *bytes = NULL;
  size_t len = 0;

  expect("options", mmgcn_options_new(&options), MMGCN_STATUS_OK, "");
  expect("options_set_device(cpu)", mmgcn_options_set_device(options, "cpu"), MMGCN_STATUS_OK, "");
  expect("options_set_device(NULL)", mmgcn_options_set_device(options, NULL),
         MMGCN_STATUS_INVALID_ARGUMENT, "device");
  expect("options_set_device('')", mmgcn_options_set_device(options, ""),
         MMGCN_STATUS_INVALID_ARGUMENT, "expected auto");
  expect("options_set_precision(f8)", mmgcn_options_set_precision(options, "f8"),
         MMGCN_STATUS_INVALID_ARGUMENT, "f8");
  expect("options_set_cpu_kernels(avx3)", mmgcn_options_set_cpu_kernels(options, "avx3"),
         MMGCN_STATUS_INVALID_ARGUMENT, "avx2");
  expect("options_set_cpu_kernels(portable)", mmgcn_options_set_cpu_kernels(options, "portable"),
         MMGCN_STATUS_OK, "");
  expect("options_set_layout(missing)", mmgcn_options_set_layout(options, "no_such_layout"),
         MMGCN_STATUS_BAD_INPUT, "no_such_layout");
  expect("options_new(NULL)", mmgcn_options_new(NULL), MMGCN_STATUS_INVALID_ARGUMENT, "out");

  /* A missing file: bad input, naming it; the out-pointer untouched. */
  expect("model_open(missing)",
         mmgcn_model_open("/nonexistent/model.safetensors", options, &untouched),
         MMGCN_STATUS_BAD_INPUT, "/nonexistent/model.safetensors");
  if (untouched != (MmgcnModel *)0x1) {
    fprintf(stderr, "FAIL model_open(missing) wrote its out-pointer\n");
    failures++;
  }
  expect("model_open(NULL path)", mmgcn_model_open(NULL, options, &model),
         MMGCN_STATUS_INVALID_ARGUMENT, "path");

  /* A truncated checkpoint, as bytes and as a file. */
  expect("demo_weights", mmgcn_demo_weights(&bytes, &len), MMGCN_STATUS_OK, "");
  expect("model_open_bytes(truncated)", mmgcn_model_open_bytes(bytes, len / 2, options, &model),
         MMGCN_STATUS_BAD_INPUT, "");
  char path[4096];
  snprintf(path, sizeof path, "%s/truncated.safetensors", argv[1]);
  FILE *f = fopen(path, "wb");
  if (!f || fwrite(bytes, 1, len / 3, f) != len / 3 || fclose(f) != 0) {
    fprintf(stderr, "could not write %s\n", path);
    return 2;
  }
  expect("model_open(truncated file)", mmgcn_model_open(path, options, &model),
         MMGCN_STATUS_BAD_INPUT, "truncated.safetensors");
  expect("model_open_bytes(NULL, 10)", mmgcn_model_open_bytes(NULL, 10, options, &model),
         MMGCN_STATUS_INVALID_ARGUMENT, "bytes");

  expect("model_open_bytes(demo)", mmgcn_model_open_bytes(bytes, len, options, &model),
         MMGCN_STATUS_OK, "");
  if (!model) return 1;
  size_t classes = 0, nodes = 0, channels = 0;
  mmgcn_model_classes(model, &classes);
  mmgcn_model_nodes(model, &nodes);
  mmgcn_model_channels(model, &channels);
  const char *name = NULL;
  expect("model_class_name(out of range)", mmgcn_model_class_name(model, classes, &name),
         MMGCN_STATUS_INVALID_ARGUMENT, "below");
  expect("model_kind(NULL model)", mmgcn_model_kind(NULL, &name), MMGCN_STATUS_INVALID_ARGUMENT,
         "model");
  expect("model_classes(NULL out)", mmgcn_model_classes(model, NULL),
         MMGCN_STATUS_INVALID_ARGUMENT, "out");

  /* A forward: motion (1, C, T, V, 1). */
  const size_t t = 24; /* short: this program also runs under valgrind */
  size_t shape[5] = {1, channels, t, nodes, 1};
  size_t n = channels * t * nodes;
  float *motion = calloc(n, sizeof *motion);
  for (size_t i = 0; i < n; i++) motion[i] = (float)((i * 37) % 101) - 50.0f;
  MmgcnTensor m = {motion, n, shape, 5};
  size_t need = 0;
  expect("model_logits_len", mmgcn_model_logits_len(model, shape, 5, &need), MMGCN_STATUS_OK, "");
  float *logits = calloc(need + 1, sizeof *logits);
  expect("model_forward(short buffer)", mmgcn_model_forward(model, &m, NULL, logits, need - 1),
         MMGCN_STATUS_INVALID_ARGUMENT, "logits");
  expect("model_forward(long buffer)", mmgcn_model_forward(model, &m, NULL, logits, need + 1),
         MMGCN_STATUS_INVALID_ARGUMENT, "logits");
  expect("model_forward(NULL logits)", mmgcn_model_forward(model, &m, NULL, NULL, need),
         MMGCN_STATUS_INVALID_ARGUMENT, "logits");
  MmgcnTensor wrong_len = {motion, n - 1, shape, 5};
  expect("model_forward(len != shape)", mmgcn_model_forward(model, &wrong_len, NULL, logits, need),
         MMGCN_STATUS_INVALID_ARGUMENT, "len");
  size_t bad_nodes[5] = {1, channels, t, nodes - 1, 1};
  MmgcnTensor wrong_nodes = {motion, channels * t * (nodes - 1), bad_nodes, 5};
  expect("model_forward(wrong node count)",
         mmgcn_model_forward(model, &wrong_nodes, NULL, logits, need), MMGCN_STATUS_BAD_INPUT,
         "node");
  motion[5] = NAN;
  expect("model_forward(NaN)", mmgcn_model_forward(model, &m, NULL, logits, need),
         MMGCN_STATUS_BAD_INPUT, "NaN");
  motion[5] = 0.0f;
  expect("model_forward", mmgcn_model_forward(model, &m, NULL, logits, need), MMGCN_STATUS_OK, "");

  int64_t labels[24];
  expect("model_segment(labels too short)",
         mmgcn_model_segment(model, &m, NULL, 12, 6, 2, labels, t - 1, NULL, 0),
         MMGCN_STATUS_INVALID_ARGUMENT, "labels");
  expect("model_segment(hop 0)", mmgcn_model_segment(model, &m, NULL, 12, 0, 2, labels, t, NULL, 0),
         MMGCN_STATUS_INVALID_ARGUMENT, "hop");
  expect("model_segment", mmgcn_model_segment(model, &m, NULL, 12, 6, 2, labels, t, NULL, 0),
         MMGCN_STATUS_OK, "");
  MmgcnSegment one;
  size_t count = 0;
  expect("label_segments(count)", mmgcn_label_segments(labels, t, NULL, 0, &count), MMGCN_STATUS_OK,
         "");
  if (count > 1) {
    expect("label_segments(too small)", mmgcn_label_segments(labels, t, &one, 1, &count),
           MMGCN_STATUS_INVALID_ARGUMENT, "room");
  }

  /* The segmenter: a NaN frame is refused and the stream goes on. */
  expect("segmenter_new(window 0)", mmgcn_segmenter_new(model, 0, 30, NULL, &seg),
         MMGCN_STATUS_INVALID_ARGUMENT, "window");
  expect("segmenter_new", mmgcn_segmenter_new(model, 12, 6, NULL, &seg), MMGCN_STATUS_OK, "");
  size_t fshape[3] = {4, channels, nodes};
  size_t fn = 4 * channels * nodes;
  float *frames = calloc(fn, sizeof *frames);
  MmgcnTensor fr = {frames, fn, fshape, 3};
  MmgcnLabels done;
  frames[fn - 1] = NAN;
  expect("segmenter_push(NaN frame)", mmgcn_segmenter_push(seg, &fr, NULL, &done, NULL),
         MMGCN_STATUS_BAD_INPUT, "frame");
  frames[fn - 1] = 1.0f;
  for (int i = 0; i < 6; i++) {
    if (mmgcn_segmenter_push(seg, &fr, NULL, &done, NULL) != MMGCN_STATUS_OK) {
      fprintf(stderr, "FAIL segmenter_push %d: %s\n", i, mmgcn_last_error());
      failures++;
    }
  }
  expect("segmenter_push(NULL frames)", mmgcn_segmenter_push(seg, NULL, NULL, &done, NULL),
         MMGCN_STATUS_INVALID_ARGUMENT, "frames");
  expect("segmenter_finish", mmgcn_segmenter_finish(seg, &done), MMGCN_STATUS_OK, "");
  if (done.len + done.start != 24) {
    fprintf(stderr, "FAIL segmenter_finish: frames %zu .. %zu, expected up to 24\n", done.start,
            done.start + done.len);
    failures++;
  }

  mmgcn_segmenter_free(seg);
  mmgcn_model_free(model);
  mmgcn_options_free(options);
  mmgcn_model_free(NULL);
  mmgcn_segmenter_free(NULL);
  mmgcn_sequences_free(NULL);
  mmgcn_options_free(NULL);
  free(frames);
  free(logits);
  free(motion);
  printf("%d failures\n", failures);
  return failures == 0 ? 0 : 1;
}
