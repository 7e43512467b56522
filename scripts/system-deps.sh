#!/usr/bin/env bash
# Debian packages the build and the tests need that cargo cannot install: ffmpeg (video
# datasets are encoded, decoded and probed with it), GStreamer (the cameras crate
# links it; the tests capture from `videotestsrc`) and Node.js with npm (the live view's
# test client is Foxglove's own, `@foxglove/ws-protocol`) and Slurm with munge (the
# cluster test starts a single-node Slurm of its own). Installs only what is missing.
set -euo pipefail

missing=()
command -v ffmpeg >/dev/null 2>&1 && command -v ffprobe >/dev/null 2>&1 || missing+=(ffmpeg)
pkg-config --exists gstreamer-1.0 gstreamer-app-1.0 2>/dev/null \
  || missing+=(pkg-config libgstreamer1.0-dev libgstreamer-plugins-base1.0-dev)
command -v node >/dev/null 2>&1 && command -v npm >/dev/null 2>&1 || missing+=(nodejs npm)
for tool in slurmctld slurmd sbatch munged; do
  command -v "$tool" >/dev/null 2>&1 || { missing+=(slurmctld slurmd slurm-client munge); break; }
done
for element in videotestsrc appsink jpegenc jpegdec v4l2src multipartdemux tcpclientsrc; do
  if ! gst-inspect-1.0 --exists "$element" 2>/dev/null; then
    missing+=(gstreamer1.0-tools gstreamer1.0-plugins-base gstreamer1.0-plugins-good)
    break
  fi
done
if [ "${#missing[@]}" -gt 0 ]; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  echo "installing: ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# (Read whole first: grep -q stopping early would fail the pipe under pipefail.)
encoders="$(ffmpeg -hide_banner -encoders 2>/dev/null)"
grep -E "libsvtav1|libx264" <<<"$encoders" || { echo "error: ffmpeg lacks both libsvtav1 and libx264" >&2; exit 1; }
pkg-config --modversion gstreamer-1.0 gstreamer-app-1.0
node --version
