#!/usr/bin/env bash
# Make SAPIEN 3 render on this machine (DESIGN.md section 7). Idempotent and fast when nothing
# is needed: if the venv's SAPIEN can already create a render device and take a picture (a GPU,
# or a CPU Vulkan driver installed earlier), it does nothing. Otherwise, on Debian 12 as root,
# it installs Mesa's lavapipe (CPU Vulkan) from bookworm-backports: SAPIEN needs Mesa >= 24.3
# (VK_KHR_external_semaphore_fd); bookworm's own Mesa 22.3 fails with "failed to find a
# rendering device".
#
# Usage: tools/setup_vulkan.sh [VENV]   (default .venv; called by `make setup`)
#        DVS_VULKAN_CHECK_ONLY=1 tools/setup_vulkan.sh [VENV]   (probe only, install nothing)
set -euo pipefail
VENV=${1:-.venv}
cd "$(dirname "$0")/.."
PY="$VENV/bin/python"
PROBE_TIMEOUT=${DVS_VULKAN_PROBE_TIMEOUT:-120}

if [ ! -x "$PY" ]; then
  echo "setup_vulkan: no python at $PY; run 'make setup' first" >&2
  exit 1
fi
if ! "$PY" -c "import importlib.util, sys; sys.exit(importlib.util.find_spec('sapien') is None)"
then
  echo "setup_vulkan: sapien is not installed in $VENV; nothing to do"
  exit 0
fi

# The probe runs in a subprocess with a timeout: a broken driver can hang as well as fail.
# The plugin's probe applies the same ICD choice (VK_ICD_FILENAMES) as the plugin at run time.
probe() {
  if "$PY" -c "import dvs_hw_sapien_rig.vulkan" 2>/dev/null; then
    timeout "$PROBE_TIMEOUT" "$PY" -m dvs_hw_sapien_rig.vulkan --quiet
  else
    timeout "$PROBE_TIMEOUT" "$PY" - <<'EOF'
import sys
import sapien
try:
    scene = sapien.Scene()
    cam = scene.add_camera("probe", 32, 24, 1.0, 0.1, 10.0)
    scene.update_render()
    cam.take_picture()
    cam.get_picture("Color")
except RuntimeError as e:
    print(f"probe: {e}", file=sys.stderr)
    sys.exit(1)
EOF
  fi
}

if probe 2>/dev/null; then
  echo "setup_vulkan: SAPIEN renders here; nothing to do"
  exit 0
fi

fix_msg() {
  cat >&2 <<'EOF'
The fix, on Debian 12 (bookworm) as root:
  1. add the suite 'bookworm-backports' (component main) to apt's sources, e.g. a file
     /etc/apt/sources.list.d/bookworm-backports.sources with the same URIs as your bookworm
     entry and 'Suites: bookworm-backports', 'Components: main';
  2. apt-get update && apt-get install -y -t bookworm-backports mesa-vulkan-drivers libvulkan1
  3. check with: .venv/bin/python -m dvs_hw_sapien_rig.vulkan
On a machine with a GPU, install its vendor's Vulkan driver instead (vulkaninfo must list it).
EOF
}

if [ "${DVS_VULKAN_CHECK_ONLY:-0}" = 1 ]; then
  echo "setup_vulkan: SAPIEN cannot render here (check only: nothing installed)" >&2
  "$PY" -m dvs_hw_sapien_rig.vulkan >&2 || true
  fix_msg
  exit 1
fi
echo "setup_vulkan: SAPIEN cannot render yet; installing lavapipe (CPU Vulkan) from" \
     "bookworm-backports"
codename=$(. /etc/os-release 2>/dev/null && echo "${VERSION_CODENAME:-}")
if [ "$codename" != "bookworm" ]; then
  echo "setup_vulkan: this is not Debian 12 (bookworm) but '${codename:-unknown}': install a Vulkan" \
       "driver with Mesa >= 24.3 (lavapipe) or your GPU's Vulkan driver yourself." >&2
  fix_msg
  exit 1
fi
if [ "$(id -u)" -ne 0 ]; then
  echo "setup_vulkan: root is needed to install packages (re-run as root: sudo bash $0 $VENV)" >&2
  fix_msg
  exit 1
fi

# Add bookworm-backports once, on the same mirror as the configured bookworm suite.
if ! grep -rqs --include='*.list' --include='*.sources' -E '(^|[[:space:]])bookworm-backports([[:space:]]|$)' \
     /etc/apt/sources.list /etc/apt/sources.list.d/; then
  uri=$(python3 - <<'EOF'
import glob, re
# deb822 files: a stanza with "Suites: ... bookworm ..." and its URIs
for path in sorted(glob.glob("/etc/apt/sources.list.d/*.sources")):
    for stanza in re.split(r"\n\s*\n", open(path).read()):
        fields = dict(re.findall(r"^(\w[\w-]*):\s*(.*)$", stanza, re.M))
        if "bookworm" in fields.get("Suites", "").split() and fields.get("URIs"):
            if "/debian-security" not in fields["URIs"]:
                print(fields["URIs"].split()[0]); raise SystemExit
# one-line format: "deb [opts] URI bookworm main"
for path in ["/etc/apt/sources.list", *sorted(glob.glob("/etc/apt/sources.list.d/*.list"))]:
    try:
        lines = open(path).read().splitlines()
    except OSError:
        continue
    for line in lines:
        m = re.match(r"^deb\s+(?:\[[^\]]*\]\s+)?(\S+)\s+bookworm\s", line)
        if m and "/debian-security" not in m.group(1):
            print(m.group(1)); raise SystemExit
EOF
)
  if [ -z "$uri" ]; then
    echo "setup_vulkan: found no apt source for the suite 'bookworm' to take the mirror from." >&2
    fix_msg
    exit 1
  fi
  keyring=/usr/share/keyrings/debian-archive-keyring.gpg
  {
    echo "Types: deb"
    echo "URIs: $uri"
    echo "Suites: bookworm-backports"
    echo "Components: main"
    [ -f "$keyring" ] && echo "Signed-By: $keyring"
  } > /etc/apt/sources.list.d/bookworm-backports.sources
  echo "setup_vulkan: added /etc/apt/sources.list.d/bookworm-backports.sources ($uri)"
fi

export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq -t bookworm-backports mesa-vulkan-drivers libvulkan1 >/dev/null

if ! probe; then
  echo "setup_vulkan: SAPIEN still cannot create a rendering device after installing lavapipe." >&2
  fix_msg
  exit 1
fi
echo "setup_vulkan: SAPIEN renders with lavapipe ($(dpkg-query -W -f='${Version}' mesa-vulkan-drivers))"
