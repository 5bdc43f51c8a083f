#!/usr/bin/env bash
# Regenerates the pictures of the README's tour (docs/images/) from the shipped scenes.
# Plans come from `trunkplan plan` with the scenes' own seeds; `trunkplan render` draws them.
# The viewer screenshot needs headless Chromium (Debian package `chromium`); it is skipped without it.
set -euo pipefail
cd "$(dirname "$0")/.."
out=docs/images
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"; [[ -n "${viewer_pid:-}" ]] && kill "$viewer_pid" 2>/dev/null || true' EXIT
mkdir -p "$out"

plan() {  # plan SCENE QUERY -> $tmp/QUERY.json
    trunkplan plan "scenes/$1.yaml" --query "$2" --json > "$tmp/$2.json"
}

# Fig. 1: the tip is held while the end of section 2 moves sideways (self_motion, free links)
plan fig1-hold-tip hold-tip-bend-section-2
trunkplan render scenes/fig1-hold-tip.yaml --plan "$tmp/hold-tip-bend-section-2.json" --view 12,-90 \
    --title "Fig. 1 maneuver: tip held, end of section 2 moved" --out "$out/fig1-hold-tip.png"

# Fig. 7: tip [1, 1, 1], links (5, 4, 3), r1 = 3, θ1 = 2π/3, θ2 = 0: the skeleton and the trunk fit to it
fig7='[{"s": 9.884785, "kappa": 0.380787, "phi": 1.192996}, {"s": 4.858162, "kappa": 0.435883, "phi": 0.522021},
       {"s": 3.778997, "kappa": 0.608384, "phi": 1.472044}]'
trunkplan render scenes/fig7-paper-units.yaml --query reach-1-1-1 --posture "$fig7" --view 20,-35 \
    --title "Fig. 7: tip [1, 1, 1], l = (5, 4, 3), θ1 = 2π/3, θ2 = 0" --out "$out/fig7-paper-units.png"

# The solution space of one tip goal: four r1 slices of (θ1, θ2), by validity and clearance
bent='[{"s": 0.40, "kappa": 1.5, "phi": 3.1}, {"s": 0.38, "kappa": 2.0, "phi": 0.0}, {"s": 0.33, "kappa": 1.0, "phi": 0.0}]'
trunkplan render scenes/fig1-hold-tip.yaml --posture "$bent" --solution-space --size 1400x800 \
    --title "Solution space of one tip goal: (r1, θ1, θ2) slices" --out "$out/solution-space.png"

# follow: the tip threads a ring along its axis; goal: through a window
plan ring-insertion thread-the-ring
trunkplan render scenes/ring-insertion.yaml --plan "$tmp/thread-the-ring.json" --size 900x720 \
    --out "$out/ring-insertion.png"
plan narrow-window through-the-window
trunkplan render scenes/narrow-window.yaml --plan "$tmp/through-the-window.json" --size 900x720 --view 18,-125 \
    --frames 4 --out "$out/narrow-window.png"

# the interactive viewer, as a browser shows it
if command -v chromium > /dev/null; then
    trunkplan view scenes/fig1-hold-tip.yaml --port 0 --posture "$bent" > "$tmp/view.out" &
    viewer_pid=$!
    for _ in $(seq 50); do grep -q "http://" "$tmp/view.out" 2> /dev/null && break; sleep 0.2; done
    url=$(grep -o "http://[^ ]*" "$tmp/view.out")
    chromium --headless=new --no-sandbox --use-gl=swiftshader --enable-unsafe-swiftshader --hide-scrollbars \
        --window-size=1400,900 --virtual-time-budget=6000 --screenshot="$tmp/viewer.png" "$url" 2> /dev/null
    python -c "from PIL import Image; Image.open('$tmp/viewer.png').convert('RGB').quantize(256).save('$out/viewer.png', optimize=True)"
fi
ls -l "$out"
