#!/usr/bin/env bash
# Installs the Debian 12 (bookworm) packages the build and the tests need.
# Idempotent: when everything is installed it changes nothing and needs no
# network; otherwise it runs `apt-get update` once, then installs.
set -euo pipefail

PACKAGES=(
  # toolchain
  build-essential cmake pkg-config ccache git
  # DDS: Cyclone DDS (C API, idlc, ddsperf for the benchmark comparison)
  cyclonedds-dev cyclonedds-tools
  # Fast DDS and fastddsgen: the interoperability check of idl/ (tests/interop)
  libfastrtps-dev fastddsgen
  # config, logging, hashing
  libprotobuf-dev protobuf-compiler libspdlog-dev libxxhash-dev
  # inference engine: GEMM, JSON headers of safetensors and config.json
  libeigen3-dev libopenblas-openmp-dev nlohmann-json3-dev
  # bf16 products on AMX (the CPU backend's precision "bf16"): oneDNN matmul
  libdnnl-dev
  # camera sources: OpenCV capture (V4L2, files, GStreamer/RTSP) and image codecs
  libopencv-core-dev libopencv-imgproc-dev libopencv-imgcodecs-dev libopencv-videoio-dev
  # the simulated cell: MuJoCo (C API), offscreen rendering with EGL (Mesa's
  # surfaceless platform, llvmpipe without a GPU), MP4 through OpenCV's FFmpeg backend
  libmujoco-dev libegl-dev libopengl-dev libegl-mesa0 libgl1-mesa-dri libopencv-imgcodecs-dev
  # recording and datasets (HDF5, robomimic's layout), training (PyTorch on
  # the CPU, progress bars, loss curves); teleoperation reads /dev/input itself
  libhdf5-dev python3-h5py python3-tqdm python3-matplotlib
  # tests; the fuzz targets (tools/fuzz.sh: clang's libFuzzer, ASan, UBSan)
  googletest libgtest-dev clang libclang-rt-14-dev libomp-14-dev llvm-14
  # the secure profile: certificates and signed permissions (tools/security/pp_pki.sh)
  openssl
  # the converters of official checkpoints and their test (torch reads .pt files)
  python3-torch python3-numpy
  # the multi-host test (network namespaces) and the real-time test (setpriv)
  iproute2 util-linux
)

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done
if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: all ${#PACKAGES[@]} packages present"
  exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
echo "install-deps: installing ${missing[*]}"
$SUDO apt-get update
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y --no-install-recommends "${missing[@]}"
