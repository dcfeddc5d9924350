# Sourced by the scripts: installs missing Debian packages (skipped quickly when all are present).
MCSCAN_PACKAGES=(
  build-essential cmake ninja-build ccache pkg-config git
  libopencv-dev libpcl-dev libcgal-dev libeigen3-dev libceres-dev libassimp-dev
  libcli11-dev libyaml-cpp-dev nlohmann-json3-dev libspdlog-dev zlib1g-dev libtinyxml2-dev
  libgtest-dev libgmock-dev libbenchmark-dev
  clang-14 libclang-rt-14-dev
  opencv-doc visp-images-data
  chromium
  # hardware back-ends (optional at configure time): ROS 1 (CRTK, endoscope topics, rosmaster for
  # the tests) and OpenIGTLink (PlusServer)
  libroscpp-dev librosbag-dev libstd-msgs-dev libgeometry-msgs-dev libsensor-msgs-dev
  ros-std-msgs python3-genmsg python3-gencpp python3-rosmaster libopenigtlink-dev
  # ROS bag input (optional): rosbag_storage's headers include pluginlib, whose ROS 2 headers
  # need rcpputils, rcutils and ament_index_cpp
  librosbag-storage-dev pluginlib-dev libclass-loader-dev librcpputils-dev librcutils-dev libament-index-cpp-dev
)

mcscan_install_deps() {
  local missing=()
  for p in "${MCSCAN_PACKAGES[@]}" "$@"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  if [ ${#missing[@]} -eq 0 ]; then return 0; fi
  echo "mcscan: installing ${missing[*]}" >&2
  local sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2
}
