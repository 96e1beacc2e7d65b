#!/usr/bin/env bash
# Fetch Mesa 25's lavapipe (CPU Vulkan) for SAPIEN into a project folder, without touching the
# system's apt setup. Debian 12's own lavapipe (Mesa 22.3) lacks descriptorBindingPartiallyBound,
# which SAPIEN 3 needs; the bookworm-backports build works headless against the system's LLVM.
# Usage: scripts/fetch_lavapipe.sh DEST   (writes DEST/lvp_icd.json; idempotent)
set -euo pipefail

dest="${1:?usage: fetch_lavapipe.sh DEST}"
version="25.0.7-2~bpo12+1"
mkdir -p "$dest"
dest="$(cd "$dest" && pwd)"
if [[ -f "$dest/lvp_icd.json" && -f "$dest/VERSION" && "$(cat "$dest/VERSION")" == "$version" ]]; then
    exit 0
fi

# The machine's own Debian mirror and keyring, so a local mirror keeps working.
uri="http://deb.debian.org/debian"
keyring="/usr/share/keyrings/debian-archive-keyring.gpg"
src=/etc/apt/sources.list.d/debian.sources
if [[ -f "$src" ]]; then
    found_uri="$(awk '/^URIs:/{u=$2} /^Suites:/{ if ($0 ~ /bookworm( |$)/ && u != "") {print u; exit} }' "$src")"
    found_key="$(awk '/^URIs:/{u=$2} /^Signed-By:/{k=$2} /^Suites:/{s=$0} /^$/{ if (s ~ /bookworm( |$)/ && k != "") {print k; exit} }' "$src")"
    [[ -n "$found_uri" ]] && uri="$found_uri"
    [[ -n "$found_key" && -f "$found_key" ]] && keyring="$found_key"
fi

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
mkdir -p "$work/sources.d" "$work/lists/partial" "$work/cache/archives/partial"
cat > "$work/sources.d/backports.sources" <<EOF
Types: deb
URIs: $uri
Suites: bookworm-backports
Components: main
Signed-By: $keyring
EOF
apt_opts=(
    -o "Dir::Etc::SourceList=/dev/null"
    -o "Dir::Etc::SourceParts=$work/sources.d"
    -o "Dir::State::Lists=$work/lists"
    -o "Dir::Cache=$work/cache"
    -o "Debug::NoLocking=1"
    -o "APT::Sandbox::User=root"
)
apt-get "${apt_opts[@]}" -qq update
(cd "$work" && apt-get "${apt_opts[@]}" -qq download "mesa-vulkan-drivers=$version")
rm -rf "$dest/root"
dpkg -x "$work"/mesa-vulkan-drivers_*.deb "$dest/root"

lib="$(find "$dest/root" -name 'libvulkan_lvp.so' | head -n1)"
json="$(find "$dest/root" -name 'lvp_icd*.json' | head -n1)"
if [[ -z "$lib" || -z "$json" ]]; then
    echo "fetch_lavapipe: libvulkan_lvp.so or its ICD json missing from mesa-vulkan-drivers $version" >&2
    exit 1
fi
python3 - "$json" "$lib" "$dest/lvp_icd.json" <<'EOF'
import json, sys
src, lib, out = sys.argv[1:]
icd = json.load(open(src))
icd["ICD"]["library_path"] = lib  # absolute: the loader must not search the system's folders
json.dump(icd, open(out, "w"), indent=2)
EOF
echo "$version" > "$dest/VERSION"
echo "lavapipe $version ready: VK_ICD_FILENAMES=$dest/lvp_icd.json"
