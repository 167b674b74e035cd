/*
 * Segments a recording with the built-in demo model through the C ABI and prints its
 * segments. The recording is a file `mmgcn scenes` writes, e.g. the built-in demo scene:
 *
 *   mmgcn scenes --demo --sequences scenes/
 *   ./segment_scene scenes/demo.json [DEVICE] [--weights FILE] [--logits OUT.f32]
 *
 * DEVICE is auto (the default), gpu, fallback, cpu or reference. --logits writes the mean
 * logits (classes x T, float32, native byte order) to OUT.f32.
 * Build: cc segment_scene.c $(pkg-config --cflags --libs mmgcn) -o segment_scene
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <mmgcn.h>

/* Prints the failed call's message and jumps to the cleanup. */
#define CHECK(call)                                                                 \
  do {                                                                              \
    MmgcnStatus status_ = (call);                                                   \
    if (status_ != MMGCN_STATUS_OK) {                                               \
      fprintf(stderr, "error (%s): %s\n", mmgcn_status_name(status_), mmgcn_last_error()); \
      goto done;                                                                    \
    }                                                                               \
  } while (0)

int main(int argc, char **argv) {
  const char *scene = NULL, *device = "auto", *weights = NULL, *logits_out = NULL;
  for (int i = 1; i < argc; i++) {
    if (strcmp(argv[i], "--weights") == 0 && i + 1 < argc) {
      weights = argv[++i];
    } else if (strcmp(argv[i], "--logits") == 0 && i + 1 < argc) {
      logits_out = argv[++i];
    } else if (!scene) {
      scene = argv[i];
    } else {
      device = argv[i];
    }
  }
  if (!scene) {
    fprintf(stderr, "usage: %s SCENE [DEVICE] [--weights FILE] [--logits OUT.f32]\n", argv[0]);
    return 2;
  }

  int rc = 1;
  MmgcnOptions *options = NULL;
  MmgcnModel *model = NULL;
  MmgcnSequences *sequences = NULL;
  int64_t *labels = NULL;
  float *logits = NULL;
  MmgcnSegment *segments = NULL;

  CHECK(mmgcn_options_new(&options));
  CHECK(mmgcn_options_set_device(options, device));
  if (weights) {
    CHECK(mmgcn_model_open(weights, options, &model));
  } else {
    const uint8_t *bytes = NULL;
    size_t len = 0;
    CHECK(mmgcn_demo_weights(&bytes, &len));
    CHECK(mmgcn_model_open_bytes(bytes, len, options, &model));
  }
  const char *kind = NULL, *opened = NULL;
  size_t classes = 0;
  CHECK(mmgcn_model_kind(model, &kind));
  CHECK(mmgcn_model_device(model, &opened));
  CHECK(mmgcn_model_classes(model, &classes));
  printf("%s, %zu classes, on %s\n", kind, classes, opened);

  CHECK(mmgcn_sequences_read(scene, model, &sequences));
  MmgcnTensor motion;
  const char *name = NULL;
  CHECK(mmgcn_sequences_motion(sequences, 0, &motion, &name));
  size_t frames = motion.shape[2];

  labels = malloc(frames * sizeof *labels);
  logits = malloc(frames * classes * sizeof *logits);
  if (!labels || !logits) {
    fprintf(stderr, "out of memory\n");
    goto done;
  }
  /* The CLI's defaults: windows of 120 frames every 30, 4 windows per forward. */
  CHECK(mmgcn_model_segment(model, &motion, NULL, 120, 30, 4, labels, frames, logits,
                            frames * classes));

  size_t count = 0;
  CHECK(mmgcn_label_segments(labels, frames, NULL, 0, &count));
  segments = malloc((count ? count : 1) * sizeof *segments);
  if (!segments) {
    fprintf(stderr, "out of memory\n");
    goto done;
  }
  CHECK(mmgcn_label_segments(labels, frames, segments, count, &count));
  printf("%s: %zu frames, %zu segments\n", name, frames, count);
  for (size_t i = 0; i < count; i++) {
    const char *label = NULL;
    CHECK(mmgcn_model_class_name(model, (size_t)segments[i].label, &label));
    printf("  %5zu .. %5zu  %s\n", segments[i].start, segments[i].end, label);
  }

  const int64_t *truth = NULL;
  size_t truth_len = 0;
  CHECK(mmgcn_sequences_labels(sequences, 0, &truth, &truth_len));
  if (truth_len == frames) {
    size_t right = 0;
    for (size_t i = 0; i < frames; i++) right += labels[i] == truth[i];
    printf("frame accuracy against the file's labels: %.2f%%\n", 100.0 * right / frames);
  }

  if (logits_out) {
    FILE *f = fopen(logits_out, "wb");
    if (!f || fwrite(logits, sizeof *logits, frames * classes, f) != frames * classes) {
      fprintf(stderr, "could not write %s\n", logits_out);
      if (f) fclose(f);
      goto done;
    }
    if (fclose(f) != 0) {
      fprintf(stderr, "could not write %s\n", logits_out);
      goto done;
    }
  }
  rc = 0;

done:
  free(segments);
  free(logits);
  free(labels);
  mmgcn_sequences_free(sequences);
  mmgcn_model_free(model);
  mmgcn_options_free(options);
  return rc;
}
