#!/usr/bin/env bash
# Record N expert demos per task and expert style, augment each to 4 sampled docks, replay the
# source (the floors) and the augmented data in ManiSkill; prints one summary per task and style,
# with the figures the engine is held to (replay rate, accuracy, robot Chamfer against its floor).
#   ./scripts/sim_validation.sh [OUT_DIR] [EPISODES] [TASKS] [EXPERTS]
#     defaults: /tmp/dockanywhere-sim, 10, "PickCube-v1 StackCube-v1", "stepwise continuous teleop"
# AUGMENT_FLAGS replaces "--docks 4", e.g. AUGMENT_FLAGS="--docks 2 --placements 2" (objects moved too).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${1:-/tmp/dockanywhere-sim}"; N="${2:-10}"; TASKS="${3:-PickCube-v1 StackCube-v1}"
EXPERTS="${4:-stepwise continuous teleop}"
mkdir -p "$OUT"
for task in $TASKS; do
for expert in $EXPERTS; do
  d="$OUT/$task/$expert"; mkdir -p "$d"
  [ -d "$d/source.zarr" ] || .venv/bin/dockanywhere sim record --task "$task" --episodes "$N" --seed 0 \
      --expert "$expert" --out "$d/source.zarr" > "$d/record.json"
  # shellcheck disable=SC2086  # the flags are words
  .venv/bin/dockanywhere augment "$d/source.zarr" ${AUGMENT_FLAGS:---docks 4} --seed 0 --scale-frames --out "$d/aug.zarr" \
      --report "$d/aug_report.json" \
      --overwrite --no-progress
  .venv/bin/python "${DOCKANYWHERE_SHARED:-../shared}/tools/check_dataset.py" "$d/aug.zarr" --source "$d/source.zarr" --report "$d/aug_report.json" \
      | tail -1 > "$d/check.txt" || true  # failures are listed in the summary
  [ -f "$d/replay_source.json" ] || .venv/bin/dockanywhere sim replay "$d/source.zarr" --task "$task" \
      --report "$d/replay_source.json" > /dev/null
  .venv/bin/dockanywhere sim replay "$d/aug.zarr" --task "$task" --report "$d/replay_aug.json" > /dev/null
  .venv/bin/python - "$d" "$task" "$expert" "${AUGMENT_FLAGS:---docks 4}" <<'PY'
import json, sys
d, task, expert, flags = sys.argv[1:5]
words = flags.split()
def count(flag):
    return int(words[words.index(flag) + 1]) if flag in words else 1
src, aug, rep = (json.load(open(f"{d}/{k}.json")) for k in ("replay_source", "replay_aug", "aug_report"))
o = aug["overall"]
def med(s, key, g):
    return (s.get(key, {}).get(g) or {}).get("median")
def ratio(s, g="robot"):
    c, f = med(s, "chamfer_mm", g), med(s, "chamfer_floor_mm", g)
    return None if c is None or not f else round(c / f, 3)
per_ep = [ratio(e) for e in aug["episodes"]]
requested = count("--docks") * count("--placements") * len(rep["source_episodes"])
print(json.dumps({"task": task, "expert": expert, "check": open(f"{d}/check.txt").read().strip(),
                  "accepted": f"{len(rep['episodes'])} of {requested} requested",
                  "replay": f"{o['success']} of {o['episodes']} ({o['success_rate']:.3f})",
                  "accuracy_median_mm": med(o, "accuracy_mm", "all"),
                  "completeness_median_mm": med(o, "completeness_mm", "all"),
                  "robot_chamfer_over_floor": ratio(o), "object_chamfer_over_floor": ratio(o, "object"),
                  "episodes_robot_chamfer_within_1.5x_floor": f"{sum(r is not None and r <= 1.5 for r in per_ep)} "
                                                               f"of {len(per_ep)}",
                  "empty_frames": o.get("empty_frames"), "source": src["overall"], "augmented": o}, indent=1))
PY
done
done
