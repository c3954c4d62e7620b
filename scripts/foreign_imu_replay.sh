#!/usr/bin/env bash
# Another producer's gyro data into the simulation (Sect. 5.2, semi-physical): a sensor_msgs/Imu bag of a
# foreign driver (/xsens/imu, 100 Hz, wall-clock stamps) -> `ssins allan` -> a scenario whose replay:
# mapping superimposes its random error (scaled to 0.01 deg/h RMS, as Fig. 6a) -> `ssins run --record` ->
# `ssins compare` with the same scenario without the replay.
#
#   scripts/foreign_imu_replay.sh [--quick] [OUT_DIR]     (default OUT_DIR: out/foreign_imu)
#
# --quick: a 0.2-h record and 2-h runs instead of 1 h and 168 h (the short form CI runs).
# The Imu bag here is synthetic (written with space_stable_ins.bags.writer); use your own instead with
# IMU_BAG=path/to/bag IMU_TOPIC=/your/imu scripts/foreign_imu_replay.sh.
set -euo pipefail
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST

RECORD_H=1.0
HOURS=168
OUT=out/foreign_imu
for arg in "$@"; do
    case "$arg" in
        --quick) RECORD_H=0.2; HOURS=2 ;;
        -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
        -*) echo "$0: unknown option $arg" >&2; exit 2 ;;
        *) OUT=$arg ;;
    esac
done
command -v ssins >/dev/null || { echo "$0: ssins not on PATH (activate the venv: . .venv/bin/activate)" >&2; exit 2; }
PYTHON=${PYTHON:-$(dirname "$(command -v ssins)")/python}
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
IMU_TOPIC=${IMU_TOPIC:-/xsens/imu}

if [ -z "${IMU_BAG:-}" ]; then
    IMU_BAG=$OUT/xsens_imu.mcap
    echo "== synthesise a foreign sensor_msgs/Imu bag: $IMU_BAG ($RECORD_H h at 100 Hz on $IMU_TOPIC)"
    "$PYTHON" - "$IMU_BAG" "$IMU_TOPIC" "$RECORD_H" <<'PY'
import sys

import numpy as np

from space_stable_ins.bags.cdr import StampedEncoder
from space_stable_ins.bags.typestore import IMU, get_typestore
from space_stable_ins.bags.writer import BagWriter

path, topic, hours = sys.argv[1], sys.argv[2], float(sys.argv[3])
rate, deg_h = 100.0, np.pi / 180 / 3600
n = int(round(hours * 3600 * rate))
rng = np.random.default_rng(42)
t = np.arange(n) / rate
# a tactical-grade gyro: constant bias, slow drift, 600-s Gauss-Markov bias wander, white noise (rad/s)
phi = np.exp(-1 / (600 * rate))
wander = np.empty((n, 3))
w = np.zeros(3)
kicks = rng.normal(0, 0.01 * deg_h * np.sqrt(1 - phi ** 2), (n, 3))
for k in range(n):
    w = phi * w + kicks[k]
    wander[k] = w
gyro = np.array([0.02, -0.01, 0.03]) * deg_h + 0.005 * deg_h * t[:, None] / 3600 + wander \
    + rng.normal(0, 0.05 * deg_h, (n, 3))
store = get_typestore()
enc = StampedEncoder(store, IMU, "xsens_imu")
col = {f: i for i, f in enumerate(enc.fields)}
values = np.zeros((n, len(enc.fields)))
values[:, col["orientation.w"]] = 1.0
values[:, col["orientation_covariance[0]"]] = -1.0            # REP-145: no orientation
for i, c in enumerate("xyz"):
    values[:, col[f"angular_velocity.{c}"]] = gyro[:, i]
values[:, col["linear_acceleration.z"]] = 9.80 + rng.normal(0, 1e-4, n)
stamps = 1_700_000_000 * 10**9 + np.rint(t * 1e9).astype(np.int64)   # a driver's wall-clock stamps
with BagWriter(path, overwrite=True) as bag:
    conn = bag.add_topic(topic, IMU)
    bag.write_block(conn, stamps, enc.encode(stamps, values))
print(f"wrote {path}: {n} sensor_msgs/Imu messages on {topic}")
PY
fi

echo "== Allan deviation of $IMU_TOPIC (x axis)"
ssins allan "$IMU_BAG" --topic "$IMU_TOPIC" --channel x --detrend linear --plot "$OUT/allan_x.png" --quiet

echo "== the same scenario without and with the replay: mapping"
for kind in plain replay; do
    cat > "$OUT/$kind.yaml" <<YAML
name: foreign_imu_$kind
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
  file: $IMU_BAG
  topic: $IMU_TOPIC
  axes: {x: x, y: y, z: z}      # angular_velocity.x/y/z of the Imu messages
  level_deg_h: 0.01             # RMS of the extracted random error, scaled (Fig. 6a: 0.01; Fig. 6b: 0.0001)
  detrend: linear
  recycle: mirror
YAML
    fi
    ssins run "$OUT/$kind.yaml" --hours "$HOURS" --out "$OUT" --record "$OUT/$kind.mcap" --force
done

echo "== compare"
ssins compare "$OUT/plain.mcap" "$OUT/replay.mcap" --out "$OUT" --json "$OUT/compare.json"
