#!/usr/bin/env bash
# Installs the C library built by `cargo build --release -p mmgcn-capi`: libmmgcn.so (with its
# soname links) and libmmgcn.a, the headers mmgcn.h and mmgcn.hpp, a pkg-config file
# (`pkg-config --cflags --libs mmgcn`) and a CMake package (`find_package(mmgcn)`).
#
#   capi/install.sh [--prefix DIR] [--libdir DIR] [--from DIR] [--destdir DIR]
#
# --prefix   where to install (default /usr/local)
# --libdir   the library folder (default PREFIX/lib)
# --from     the folder holding the built libmmgcn_capi.{so,a} (default
#            $CARGO_TARGET_DIR/release, else target/release of this repository)
# --destdir  a staging root prepended to every path written (packagers' DESTDIR); the files
#            still name PREFIX
# Linux only for now (the soname and the static library's system libraries are Linux's).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(dirname "$here")"

prefix=/usr/local
libdir=
from="${CARGO_TARGET_DIR:-$root/target}/release"
destdir=
while [ $# -gt 0 ]; do
  case "$1" in
    --prefix) prefix="$2"; shift 2 ;;
    --libdir) libdir="$2"; shift 2 ;;
    --from) from="$2"; shift 2 ;;
    --destdir) destdir="$2"; shift 2 ;;
    -h|--help) sed -n 2,15p "$0"; exit 0 ;;
    *) echo "install.sh: unknown argument '$1' (expected --prefix, --libdir, --from or --destdir)" >&2; exit 2 ;;
  esac
done
if [ "$(uname -s)" != Linux ]; then
  echo "install.sh: Linux only for now; found $(uname -s)" >&2
  exit 2
fi
libdir="${libdir:-$prefix/lib}"
includedir="$prefix/include"
for f in libmmgcn_capi.so libmmgcn_capi.a; do
  if [ ! -f "$from/$f" ]; then
    echo "install.sh: expected $from/$f; build it first: cargo build --release -p mmgcn-capi" >&2
    exit 1
  fi
done

version="$(sed -n 's/^version = "\(.*\)"/\1/p' "$here/Cargo.toml" | head -1)"
major="${version%%.*}"
rest="${version#*.}"
minor="${rest%%.*}"
if [ "$major" = 0 ]; then abi="$major.$minor"; else abi="$major"; fi
soname="libmmgcn.so.$abi"
shared_file="libmmgcn.so.$version"
# What a Rust static library needs from the system (rustc --print native-static-libs).
static_libs="-lgcc_s -lutil -lrt -lpthread -lm -ldl -lc"
static_libs_cmake="gcc_s;util;rt;m;dl;c"

install -d "$destdir$libdir/pkgconfig" "$destdir$libdir/cmake/mmgcn" "$destdir$includedir"
install -m 755 "$from/libmmgcn_capi.so" "$destdir$libdir/$shared_file"
ln -sf "$shared_file" "$destdir$libdir/$soname"
ln -sf "$soname" "$destdir$libdir/libmmgcn.so"
install -m 644 "$from/libmmgcn_capi.a" "$destdir$libdir/libmmgcn.a"
install -m 644 "$here/include/mmgcn.h" "$here/include/mmgcn.hpp" "$destdir$includedir/"

fill() {
  sed -e "s|@PREFIX@|$prefix|g" -e "s|@LIBDIR@|$libdir|g" -e "s|@INCLUDEDIR@|$includedir|g" \
      -e "s|@VERSION@|$version|g" -e "s|@MAJOR@|$major|g" -e "s|@MINOR@|$minor|g" \
      -e "s|@SONAME@|$soname|g" -e "s|@SHARED_FILE@|$shared_file|g" \
      -e "s|@STATIC_LIBS@|$static_libs|g" -e "s|@STATIC_LIBS_CMAKE@|$static_libs_cmake|g" "$1" > "$2"
}
fill "$here/cmake/mmgcn.pc.in" "$destdir$libdir/pkgconfig/mmgcn.pc"
fill "$here/cmake/mmgcnConfig.cmake.in" "$destdir$libdir/cmake/mmgcn/mmgcnConfig.cmake"
fill "$here/cmake/mmgcnConfigVersion.cmake.in" "$destdir$libdir/cmake/mmgcn/mmgcnConfigVersion.cmake"
echo "installed mmgcn $version under $destdir$prefix (library $libdir/$shared_file, headers $includedir)"
