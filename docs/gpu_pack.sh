#!/usr/bin/env bash
# Pack the dependency wheels of WHL (default .whl, filled by the wheel tool) as DEST/site.tar.xz
# (default .gpu-site): every wheel unpacked into one folder, as `pip install --target` lays them
# out (none of them has a .data folder; checked here), then tar and xz: 33 MB for 50 MB of wheels.
# docs/gpu_run.sh installs it with WHL=DEST. Written to a temporary name and renamed, so an
# interrupted pack leaves no archive that looks complete.
# Usage: bash docs/gpu_pack.sh [WHL] [DEST]
set -euo pipefail
whl=${1:-.whl}; dest=${2:-.gpu-site}
ls "$whl"/*.whl > /dev/null 2>&1 || { echo "error: WHL='$whl' is invalid: allowed a folder of .whl files" >&2; exit 2; }
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
for w in "$whl"/*.whl; do
  if unzip -Z1 "$w" | grep -q '^[^/]*\.data/'; then
    echo "error: $w has a .data folder, which only pip installs right: install WHL='$whl' with pip" >&2; exit 2
  fi
  unzip -q -o "$w" -d "$tmp/site"
done
mkdir -p "$dest"
tar -C "$tmp/site" -cf - . | xz -T0 -9 > "$dest/site.tar.xz.part"
mv "$dest/site.tar.xz.part" "$dest/site.tar.xz"
du -h "$dest/site.tar.xz"
