#!/usr/bin/env bash
# Table 1 of the paper on simulation: `mcscan simulate recording` for both scenes x the three
# motion profiles x axes x, y, z x N trials, `mcscan fit-motion` on each, then a table of
# mean +- std of tau (frames) and b (mm), estimated vs ground truth (ground_truth.yaml).
# A second pass (--perturbed) switches on image noise, period/amplitude jitter and deformation.
#
#   evaluation/table1.sh [--mcscan BIN] [--out DIR] [--trials N] [--jobs J] [--perturbed] [--only-perturbed]
#                        [--scenes "phantom exvivo"] [--profiles "1 2 3"] [--axes "x y z"]
#
# Recordings and fits are kept in DIR (default /tmp/mcscan-table1) and reused when present, so
# an interrupted run resumes. The Markdown table is printed and written to DIR/table1.md.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
MCSCAN="${MCSCAN:-$here/../build/bin/mcscan}"
OUT=/tmp/mcscan-table1
TRIALS=3
JOBS=2
CLEAN=1
PERTURBED=0
SCENES="phantom exvivo"
PROFILES="1 2 3"
AXES="x y z"
# Perturbed run: sensor noise 4 grey levels, 3 % cycle-to-cycle period/amplitude jitter, 0.3 mm swelling at inhale.
PERTURB_ARGS="--noise 4 --jitter 0.03 --deformation 0.3"
while [[ $# -gt 0 ]]; do
  case "$1" in
    --mcscan) MCSCAN="$2"; shift 2 ;;
    --out) OUT="$2"; shift 2 ;;
    --trials) TRIALS="$2"; shift 2 ;;
    --jobs) JOBS="$2"; shift 2 ;;
    --perturbed) PERTURBED=1; shift ;;
    --only-perturbed) PERTURBED=1; CLEAN=0; shift ;;
    --scenes) SCENES="$2"; shift 2 ;;
    --profiles) PROFILES="$2"; shift 2 ;;
    --axes) AXES="$2"; shift 2 ;;
    -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
    *) echo "table1.sh: unknown option '$1'" >&2; exit 2 ;;
  esac
done
[[ -x "$MCSCAN" ]] || { echo "table1.sh: mcscan not found at '$MCSCAN' (set --mcscan or MCSCAN)" >&2; exit 2; }
mkdir -p "$OUT"

# Seconds per profile: >= 2.4 cycles (P1 tau 75 frames = 3 s; P2, P3 tau 125 frames = 5 s).
seconds_for() { case "$1" in 1) echo 8 ;; *) echo 12 ;; esac; }

jobs_file="$OUT/jobs.txt"
: > "$jobs_file"
variants=()
[[ $CLEAN == 1 ]] && variants+=(clean)
[[ $PERTURBED == 1 ]] && variants+=(perturbed)
for variant in "${variants[@]}"; do
  for scene in $SCENES; do
    for profile in $PROFILES; do
      for axis in $AXES; do
        for trial in $(seq 1 "$TRIALS"); do
          echo "$variant $scene $profile $axis $trial" >> "$jobs_file"
        done
      done
    done
  done
done

run_one() {
  local variant=$1 scene=$2 profile=$3 axis=$4 trial=$5
  local name="$variant-$scene-p$profile-$axis-t$trial"
  local dir="$OUT/$name"
  local seed=$((trial * 100 + profile * 10 + $(printf '%d' "'$axis") % 7))
  local extra=""
  [[ $variant == perturbed ]] && extra="$PERTURB_ARGS" || extra="--noise 2"
  if [[ ! -f "$dir/ground_truth.yaml" ]] || ! grep -q "complete: true" "$dir/recording.yaml" 2>/dev/null; then
    "$MCSCAN" --log-level warn simulate recording --scene "$scene" --profile "$profile" --axis "$axis" \
      --seconds "$(seconds_for "$profile")" --seed "$seed" $extra --out "$dir" --overwrite > "$dir.sim.log" 2>&1 ||
      { echo "simulate failed: $name (see $dir.sim.log)" >&2; return 0; }
  fi
  if [[ ! -f "$dir/fit.json" ]]; then
    "$MCSCAN" --log-level warn fit-motion "$dir" --quiet --json "$dir/fit.json.tmp" > "$dir.fit.log" 2>&1 || true
    [[ -f "$dir/fit.json.tmp" ]] && mv "$dir/fit.json.tmp" "$dir/fit.json"
  fi
  # Eq. (1) fitted to the simulator's true trajectory (ground_truth.csv): what a perfect tracker
  # would give. With jitter the realised period and amplitude differ from the nominal ones.
  if [[ -f "$dir/ground_truth.csv" && ! -f "$dir/gt_fit.json" ]]; then
    awk -F, 'NR > 1 { print $2 "," $3 "," $4 "," $5 }' "$dir/ground_truth.csv" > "$dir/gt_trace.csv"
    "$MCSCAN" --log-level warn fit-motion --trace "$dir/gt_trace.csv" --json "$dir/gt_fit.json" > /dev/null 2>&1 || true
  fi
  echo "done $name"
}
export -f run_one seconds_for
export MCSCAN OUT PERTURB_ARGS

start=$(date +%s)
xargs -P "$JOBS" -L 1 bash -c 'run_one $0 $1 $2 $3 $4' < "$jobs_file"
echo "table1.sh: $(wc -l < "$jobs_file") runs in $(( $(date +%s) - start )) s" >&2

python3 - "$OUT" "$jobs_file" <<'PY' | tee "$OUT/table1.md"
import json, math, os, re, sys
out, jobs = sys.argv[1], sys.argv[2]
rows = {}
failures = []
for line in open(jobs):
    variant, scene, profile, axis, trial = line.split()
    d = os.path.join(out, f"{variant}-{scene}-p{profile}-{axis}-t{trial}")
    gt = {}
    try:
        for l in open(os.path.join(d, "ground_truth.yaml")):
            m = re.match(r"^(tau_frames|b_mm):\s*([-0-9.eE]+)", l)
            if m: gt[m.group(1)] = float(m.group(2))
        fit = json.load(open(os.path.join(d, "fit.json")))
        try: gfit = json.load(open(os.path.join(d, "gt_fit.json")))
        except (OSError, ValueError): gfit = None
    except (OSError, ValueError) as e:
        failures.append(f"{d}: {e}"); continue
    if not fit.get("converged"):
        failures.append(f"{d}: not converged: {fit.get('message')}"); continue
    r = rows.setdefault((variant, scene, int(profile)), {"tau": [], "b": [], "tau_gt": gt["tau_frames"], "b_gt": gt["b_mm"],
                                                          "gtau": [], "gb": []})
    r["tau"].append(fit["tau_frames"]); r["b"].append(fit["b_mm"])
    if gfit and gfit.get("converged"):
        r["gtau"].append(gfit["tau_frames"]); r["gb"].append(gfit["b_mm"])
def ms(v):
    n = len(v); m = sum(v) / n
    s = math.sqrt(sum((x - m) ** 2 for x in v) / (n - 1)) if n > 1 else 0.0
    return m, s
print("| Scene (run) | P1 tau (frames) | P1 b (mm) | P2 tau (frames) | P2 b (mm) | P3 tau (frames) | P3 b (mm) |")
print("|---|---|---|---|---|---|---|")
ok = True
checked = 0
for variant in ("clean", "perturbed"):
    for scene in ("phantom", "exvivo"):
        if not any(k[0] == variant and k[1] == scene for k in rows): continue
        est, gtr, tru = [], [], []
        for p in (1, 2, 3):
            r = rows.get((variant, scene, p))
            if not r: est += ["-", "-"]; gtr += ["-", "-"]; tru += ["-", "-"]; continue
            mt, st = ms(r["tau"]); mb, sb = ms(r["b"])
            est += [f"{mt:.2f} ± {st:.2f} (n={len(r['tau'])})", f"{mb:.3f} ± {sb:.3f}"]
            gtr += [f"{r['tau_gt']:.2f}", f"{r['b_gt']:.2f}"]
            if r["gtau"]:
                gmt, gst = ms(r["gtau"]); gmb, gsb = ms(r["gb"])
                tru += [f"{gmt:.2f} ± {gst:.2f}", f"{gmb:.3f} ± {gsb:.3f}"]
            else:
                tru += ["-", "-"]
            if variant == "clean":
                checked += 1
                ok &= abs(mt - r["tau_gt"]) <= 0.1 and st <= 0.25 and abs(mb - r["b_gt"]) <= 0.05 and sb <= 0.08
        label = "Phantom" if scene == "phantom" else "Ex vivo"
        print(f"| {label} estimated ({variant}) | " + " | ".join(est) + " |")
        print(f"| {label} ground truth (nominal) | " + " | ".join(gtr) + " |")
        print(f"| {label} Eq. (1) fit to the true trajectory | " + " | ".join(tru) + " |")
print()
print("Targets (clean): |mean tau - gt| <= 0.1 frames, std <= 0.25; |mean b - gt| <= 0.05 mm, std <= 0.08 mm: "
      + (("MET" if ok else "NOT MET") if checked else "n/a (no clean run)"))
for f in failures: print("FAILED:", f)
PY
