# Builds the C example against the installed library (capi/install.sh), found by pkg-config.
CFLAGS ?= -O2 -Wall -Wextra -std=c11
segment_scene: segment_scene.c
	$(CC) $(CFLAGS) $< $$(pkg-config --cflags --libs mmgcn) -o $@
clean:
	rm -f segment_scene
