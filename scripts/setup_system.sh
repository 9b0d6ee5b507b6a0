#!/usr/bin/env bash
# Debian packages for headless EGL rendering (pyrender on Mesa's software rasteriser).
# Installs only what is missing, and only when it can (root + apt-get); otherwise it says what is needed.
set -euo pipefail
pkgs=(libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1)
missing=()
if command -v dpkg-query >/dev/null 2>&1; then
  for p in "${pkgs[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
fi
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "installing Debian packages for headless EGL: ${missing[*]}"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
else
  echo "warning: missing Debian packages for headless rendering: ${missing[*]} (run as root to install them)" >&2
fi
