#!/usr/bin/env bash
# Domain randomisation cost, one core, side by side in one criterion run (benches/randomise.rs): CPU per frame of
# the full farm with every randomisation group on and one camera vs the fixed arena (target ≤ 1.3×), each added
# camera's cost vs its own bare render + encode, as medians of criterion's samples.
#   bash benches/randomise.sh                 # release build (cargo bench)
#   PROFILE=dev bash benches/randomise.sh     # the dev profile (opt-level 3, as the tests)
set -euo pipefail
PROFILE_ARGS=()
[ -n "${PROFILE:-}" ] && PROFILE_ARGS=(--profile "$PROFILE")
cargo bench "${PROFILE_ARGS[@]}" --bench randomise -- --noplot >&2
echo "machine: $(nproc) cores, load $(cut -d' ' -f1-3 /proc/loadavg), $(date -u +%F)"
python3 - <<'PY'
import json, glob, os
def median_us_per_frame(group, name, frames):
    hits = glob.glob(f"target/criterion/{group}/{name.replace('/', '_')}/new/estimates.json")
    if not hits:
        hits = glob.glob(f"target/criterion/{group}/{name}/new/estimates.json")
    with open(hits[0]) as f:
        return json.load(f)["median"]["point_estimate"] / 1e3 / frames
gen = {n: median_us_per_frame("generate", f"{n}/128", 600) for n in
       ["fixed", "randomised", "randomised-sensor-noise", "randomised+oblique", "randomised+head",
        "randomised+oblique+head"]}
cam = {n: median_us_per_frame("camera", f"{n}/128", 150) for n in
       ["render/overhead", "render/oblique", "render/head", "encode/oblique"]}
base = gen["fixed"]
print("| generate, 4 × 150 frames, 128×128, --jobs 1 | µs/frame (median) | × fixed |")
print("|---|---|---|")
for n, v in gen.items():
    print(f"| {n} | {v:.1f} | {v / base:.2f} |")
print()
print("| added camera | added µs/frame | its bare render | + bare encode | = own render + encode |")
print("|---|---|---|---|---|")
enc = cam["encode/oblique"]
for n in ["oblique", "head"]:
    added = gen[f"randomised+{n}"] - gen["randomised"]
    r = cam[f"render/{n}"]
    print(f"| {n} | {added:.1f} | {r:.1f} | {enc:.1f} | {r + enc:.1f} |")
print(f"\n(bare render of the randomised overhead camera: {cam['render/overhead']:.1f} µs/frame)")
PY
