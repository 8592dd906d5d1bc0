#!/usr/bin/env bash
# The libtorch training backend (issue 44): a CPU libtorch for `--features tch`, assembled
# from PyPI alone (no download.pytorch.org), then `toolchain` built against it.
#
# tch 0.22 (burn-tch 0.22) wants PyTorch 2.9.0. PyPI's Linux wheel of it is the CUDA
# build; from it this takes libtorch_cpu, c10 and gomp, and the two small CUDA runtime
# wheels libtorch_cpu names (cudart, cupti; loaded, unused without a GPU). Its libtorch.so
# names the 1 GB libtorch_cuda too, so a stub libtorch.so linking libtorch_cpu stands in
# for it. About 0.9 GB downloaded, 0.5 GB kept under target/libtorch.
#
# usage: scripts/setup-tch.sh    # then: target/tch/release/toolchain train ... --device tch
# The default build and CI stay on Burn's flex backend; this is for long training runs.
set -euo pipefail
cd "$(dirname "$0")/.."
torch=2.9.0 cuda=12.8.90
dest=target/libtorch
if [ ! -e "$dest/lib/libtorch_cpu.so" ]; then
  wheels=target/libtorch-wheels
  mkdir -p "$wheels"
  py=python3
  if ! "$py" -m pip --version > /dev/null 2>&1; then  # a Python without pip: a venv has it
    python3 -m venv target/tch-venv && py=target/tch-venv/bin/python
  fi
  # The Linux x86-64 wheels for CPython 3.11, whatever Python runs pip (only libraries are
  # taken from them).
  "$py" -m pip download --quiet --disable-pip-version-check --no-deps -d "$wheels" \
    --only-binary=:all: --python-version 3.11 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux2014_x86_64 \
    "torch==$torch" "nvidia-cuda-runtime-cu12==$cuda" "nvidia-cuda-cupti-cu12==$cuda"
  rm -rf "$dest.partial" && mkdir -p "$dest.partial/lib"
  python3 - "$wheels" "$dest.partial" <<'PY'
import glob, os, sys, zipfile
wheels, dest = sys.argv[1:3]
keep = ("libtorch_cpu.so", "libc10.so", "libgomp.so.1", "libcudart.so.12", "libcupti.so.12")
for w in sorted(glob.glob(f"{wheels}/*.whl")):
    with zipfile.ZipFile(w) as z:
        for n in z.namelist():
            base = os.path.basename(n)
            if n.startswith("torch/include/") and not n.endswith("/"):
                out = os.path.join(dest, n[len("torch/"):])
            elif base in keep and "/lib/" in n:
                out = os.path.join(dest, "lib", base)
            else:
                continue
            os.makedirs(os.path.dirname(out), exist_ok=True)
            with z.open(n) as src, open(out, "wb") as dst:
                dst.write(src.read())
PY
  echo "$torch" > "$dest.partial/build-version"
  printf 'void sole_tch_stub(void) {}\n' > "$dest.partial/stub.c"
  cc -shared -fPIC -o "$dest.partial/lib/libtorch.so" "$dest.partial/stub.c" \
    -Wl,--no-as-needed -L"$dest.partial/lib" -ltorch_cpu -Wl,-rpath,'$ORIGIN'
  rm "$dest.partial/stub.c"
  rm -rf "$dest" && mv "$dest.partial" "$dest"
  rm -rf "$wheels"
fi
export LIBTORCH="$PWD/$dest" LD_LIBRARY_PATH="$PWD/$dest/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
CARGO_TARGET_DIR=target/tch cargo build --release --locked -p toolchain --features tch
echo "built target/tch/release/toolchain (libtorch $torch, CPU); run it with LD_LIBRARY_PATH=$PWD/$dest/lib" >&2
