#!/usr/bin/env bash
# Regenerate docs/img/recording_cross_path_2d_4.png: a screenshot of the native Rerun viewer
# showing `trajopt compare cross_path_2d_4 --methods relax,nlp --record ...`.
#
# Works without a display or GPU: the viewer runs under Xvfb and renders with Mesa's
# software Vulkan driver (lavapipe); Mesa's OpenGL driver lacks the R32Float render target
# the viewer needs. Debian packages: xvfb mesa-vulkan-drivers.
#   apt-get install -y xvfb mesa-vulkan-drivers
# WINIT_X11_SCALE_FACTOR=1 and a screen larger than the window keep the (centred) mouse
# pointer off the window, so no hover tooltip lands in the picture.
set -euo pipefail
cd "$(dirname "$0")/../.."
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
trajopt compare cross_path_2d_4 --methods relax,nlp --record "$tmp/cross.rrd" >/dev/null
WINIT_X11_SCALE_FACTOR=1 xvfb-run -a -s "-screen 0 3000x2000x24" \
    python -m rerun_cli "$tmp/cross.rrd" --renderer vulkan --window-size 1400x800 \
    --screenshot-to "$tmp/shot.png" >/dev/null 2>&1
python - "$tmp/shot.png" docs/img/recording_cross_path_2d_4.png <<'EOF'
import sys
from PIL import Image

img = Image.open(sys.argv[1]).convert("RGB")
img.thumbnail((1400, 1400))
img.save(sys.argv[2], optimize=True)
print(sys.argv[2], img.size)
EOF
