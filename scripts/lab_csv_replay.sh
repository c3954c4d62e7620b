#!/usr/bin/env bash
# A lab's comagnetometer log into the simulation (Sect. 5.2, semi-physical): a CSV as a data acquisition
# writes it (comment preamble, header with units, the x channel in volts, a gap, a NaN) -> `ssins raw import`
# (calibration, checks, the table of what it did) -> `ssins allan` -> a scenario whose replay: mapping
# superimposes its random error (scaled to 0.01 deg/h RMS, as Fig. 6a) -> `ssins run --record` ->
# `ssins compare` with the same scenario without the replay.
#
#   scripts/lab_csv_replay.sh [--quick] [OUT_DIR]     (default OUT_DIR: out/lab_csv)
#
# --quick: a 0.1-h log and 2-h runs instead of 1 h and 168 h (the short form CI runs).
# The CSV here is synthetic (white noise, bias, a 600-s Gauss-Markov wander); use your own instead with
# LAB_CSV=path/to/log.csv and the import options in IMPORT_OPTS (see `ssins raw import --help`).
set -euo pipefail
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST

RECORD_H=1.0
HOURS=168
OUT=out/lab_csv
for arg in "$@"; do
    case "$arg" in
        --quick) RECORD_H=0.1; HOURS=2 ;;
        -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
        -*) echo "$0: unknown option $arg" >&2; exit 2 ;;
        *) OUT=$arg ;;
    esac
done
command -v ssins >/dev/null || { echo "$0: ssins not on PATH (activate the venv: . .venv/bin/activate)" >&2; exit 2; }
PYTHON=${PYTHON:-$(dirname "$(command -v ssins)")/python}
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)

if [ -z "${LAB_CSV:-}" ]; then
    LAB_CSV=$OUT/lab_log.csv
    # gyro_x in volts: V = K Omega + V0 with K = 0.002 V/(deg/h), V0 = 0.25 V; gyro_y in deg/h
    IMPORT_OPTS=(--time time --rate 200 --x gyro_x --y gyro_y --scale x=0.002 --offset x=0.25
                 --scale-unit "V/(deg/h)" --field cell_temperature=T_cell --on-nonfinite fill --on-gap fill)
    echo "== write a lab CSV: $LAB_CSV ($RECORD_H h at 200 Hz)"
    "$PYTHON" - "$LAB_CSV" "$RECORD_H" <<'PY'
import sys

import numpy as np
from scipy import signal

path, hours = sys.argv[1], float(sys.argv[2])
rate = 200.0
n = int(round(hours * 3600 * rate))
rng = np.random.default_rng(7)
t = np.arange(n) / rate
phi = np.exp(-1 / (600 * rate))                   # 600-s Gauss-Markov wander, 0.003 deg/h
wander = signal.lfilter([0.003 * np.sqrt(1 - phi ** 2)], [1, -phi], rng.standard_normal((2, n)), axis=1)
x = 0.02 + wander[0] + 0.01 * np.sqrt(rate) * rng.standard_normal(n)     # deg/h (white: 0.01 deg/h/sqrt(Hz))
y = -0.01 + wander[1] + 0.01 * np.sqrt(rate) * rng.standard_normal(n)
volts = 0.002 * x + 0.25
temp = 463.15 + 0.005 * np.sin(2 * np.pi * t / 1800)
keep = np.ones(n, bool)
keep[1000:1004] = False                           # the logger missed 4 samples
volts[2000] = np.nan                              # and wrote one NaN
with open(path, "w") as f:
    f.write("# comagnetometer prototype, DAQ log\n# x channel: lock-in output in volts\n")
    f.write("time [s],gyro_x [V],gyro_y [deg/h],T_cell [K]\n")
    np.savetxt(f, np.column_stack([t, volts, y, temp])[keep], fmt=["%.3f", "%.9f", "%.6f", "%.6f"], delimiter=",")
print(f"wrote {path}: {int(keep.sum())} rows")
PY
else
    read -r -a IMPORT_OPTS <<< "${IMPORT_OPTS:-}"
fi

echo "== import it as a raw-data bag"
ssins raw import "$LAB_CSV" --out "$OUT/lab_raw" "${IMPORT_OPTS[@]}" --force --quiet

echo "== Allan deviation of the x channel"
ssins allan "$OUT/lab_raw" --channel x --detrend linear --plot "$OUT/allan_x.png" --quiet

echo "== the same scenario without and with the replay: mapping"
for kind in plain replay; do
    cat > "$OUT/$kind.yaml" <<YAML
name: lab_csv_$kind
start: {latitude_deg: 40.0, longitude_deg: 116.3, altitude_m: -100.0}
duration_h: 168.0
imu_rate_hz: 200.0
nav_rate_hz: 10.0
output_interval_s: 60.0
seed: 1
errors:
  gyro:
    bias_deg_h: [0.0001, 0.0001, 0.0001]
    scale_factor_ppm: [1.0, 1.0, 1.0]
    misalignment_arcsec: {xz: 2.0, yz: 2.0}
  accel:
    bias_ug: [1.0, 1.0, 1.0]
YAML
    if [ "$kind" = replay ]; then
        cat >> "$OUT/$kind.yaml" <<YAML
replay:
  file: $OUT/lab_raw
  topic: /comag/raw
  axes: {x: rate_x, y: rate_y, z: rate_x}
  level_deg_h: 0.01             # RMS of the extracted random error, scaled (Fig. 6a: 0.01; Fig. 6b: 0.0001)
  detrend: linear
  thermal_regression: true      # on the imported cell temperature
  recycle: mirror
YAML
    fi
    ssins run "$OUT/$kind.yaml" --hours "$HOURS" --out "$OUT" --record "$OUT/$kind.mcap" --force
done

echo "== compare"
ssins compare "$OUT/plain.mcap" "$OUT/replay.mcap" --out "$OUT" --json "$OUT/compare.json"
