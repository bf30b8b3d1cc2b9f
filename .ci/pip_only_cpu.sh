#!/usr/bin/env bash
# The path a pip-only user takes on a CPU that the pyopencl wheel's PoCL cannot compile for
# (an AMD Zen 5, issue 25), on whatever CPU CI has. Run in a private mount namespace
# (`unshare -m`, as root): the system's OpenCL drivers are hidden (a tmpfs over
# /etc/OpenCL/vendors) and the wheel's PoCL is made to fail every build (its OpenCL C
# headers hidden: its real compiler then stops with "file not found"), so Intel's CPU
# runtime from the intel-cpu extra must be found, registered and chosen by tbuffer itself.
set -euo pipefail
mount -t tmpfs none /etc/OpenCL/vendors
pocl_include=$(python3 -c 'import os, pocl_binary_distribution as p; print(os.path.join(os.path.dirname(p.__file__), ".libs/share/pocl/include"))')
mount -t tmpfs none "$pocl_include"
work=$(mktemp -d)
export TBUFFER_CACHE_DIR="$work/tbuffer-cache" POCL_CACHE_DIR="$work/pocl-cache"   # nothing cached
unset PYOPENCL_CTX

echo "== pip-only machine whose PoCL cannot build: tbuffer info"
tbuffer info | tee "$work/info.txt"
grep -q '^  \[.*PoCL 3.0.*| fails: ' "$work/info.txt"          # the wheel's PoCL, with its reason
grep -q '^\* \[.*Intel(R) OpenCL' "$work/info.txt"               # ... and the fallback in use

echo "== tbuffer render teapot on the fallback"
tbuffer render teapot -o "$work/teapot.exr" --width 128 --height 128
test -s "$work/teapot.exr"

echo "== nothing builds (fallback switched off): one paragraph, exit 2, no file"
set +e
TBUFFER_OPENCL_FALLBACK=0 tbuffer render teapot -o "$work/none.exr" 2> "$work/none.txt"
status=$?
set -e
cat "$work/none.txt"
test "$status" -eq 2
test ! -e "$work/none.exr"
test "$(grep -c . "$work/none.txt")" -eq 1
grep -q "pocl-opencl-icd" "$work/none.txt"

echo "== the README's test command on the fallback (the whole suite: a Zen 5 pip-only user runs it)"
python3 -m pytest -q -p no:cacheprovider
