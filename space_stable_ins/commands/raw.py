"""``ssins raw``: comagnetometer raw-data bags (Sect. 5.2 of the paper).

* ``ssins raw synth --hours 7 --rate 200 --out BAG [...]`` synthesises a
  record with the noise model of :mod:`space_stable_ins.core.rawdata`
  (ComagnetometerSample messages, rosbag2 mcap or sqlite3);
* ``ssins raw info BAG`` lists the topics of any bag.
"""

import sys
import time

from .. import checks
from ..cli import CommandError

#: bytes per ComagnetometerSample in a raw-data bag (measured: 4.73 MB for 36,000 samples, mcap; sqlite3 less)
BAG_BYTES_PER_SAMPLE = 140


class Progress:
    """Progress on stderr: a percentage every ``step`` (fraction) and the elapsed time."""

    def __init__(self, label, step=0.1, stream=None, enabled=True):
        self.label, self.step = label, step
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.t0 = time.perf_counter()
        self.next = step

    def __call__(self, fraction):
        if not self.enabled:
            return
        if fraction >= self.next - 1e-12 or fraction >= 1.0:
            el = time.perf_counter() - self.t0
            print(f"{self.label}: {100 * min(fraction, 1.0):5.1f} %  ({el:.1f} s)", file=self.stream, flush=True)
            while self.next <= fraction + 1e-12:
                self.next += self.step


def add_parser(subparsers):
    p = subparsers.add_parser("raw", help="comagnetometer raw-data bags: synthesise, inspect")
    sub = p.add_subparsers(dest="raw_command", required=True)
    s = sub.add_parser("synth", help="write a synthetic raw-data bag (noise model parameterised by "
                       "Allan figures; defaults: RMS 0.01 deg/h over 7 h at 200 Hz)")
    s.add_argument("--out", required=True, help="output bag (a rosbag2 directory)")
    s.add_argument("--hours", type=float, default=7.0, help="record length, h (default 7)")
    s.add_argument("--rate", type=float, default=200.0, help="sample rate, Hz (default 200)")
    s.add_argument("--seed", type=int, default=1)
    s.add_argument("--format", choices=("mcap", "sqlite3"), default="mcap", help="rosbag2 storage")
    s.add_argument("--topic", default="/comag/raw")
    s.add_argument("--frame-id", default="comag_polar")
    s.add_argument("--force", action="store_true", help="replace an existing bag at --out")
    add_model_arguments(s)
    s.add_argument("--quiet", action="store_true", help="no progress output")
    s.set_defaults(func=run_synth)
    i = sub.add_parser("info", help="list the topics of a bag")
    i.add_argument("bag")
    i.set_defaults(func=run_info)
    return p


def add_model_arguments(parser):
    """Noise-model options of :class:`core.rawdata.RawModel` (users' units)."""
    from ..core.rawdata import RawModel
    d = RawModel()
    g = parser.add_argument_group("noise model (per rate channel)")
    g.add_argument("--arw", type=float, default=d.arw_deg_sqrt_h,
                   help=f"angle random walk, deg/sqrt(h) (default {d.arw_deg_sqrt_h:g})")
    g.add_argument("--bias-instability", type=float, default=d.bias_instability_deg_h,
                   help=f"bias instability B, deg/h (Allan floor 0.664 B; default {d.bias_instability_deg_h:g})")
    g.add_argument("--rrw", type=float, default=d.rrw_deg_h_sqrt_h,
                   help=f"rate random walk, deg/h/sqrt(h) (default {d.rrw_deg_h_sqrt_h:g})")
    g.add_argument("--drift", type=float, default=d.drift_deg_h_per_h,
                   help=f"linear drift, deg/h per hour (default {d.drift_deg_h_per_h:g})")
    g.add_argument("--thermal", type=float, default=d.thermal_deg_h_per_k,
                   help="coupling to the cell-temperature deviation, deg/h per K (default 0)")
    g.add_argument("--periodic-amp", type=float, default=d.periodic_amp_deg_h,
                   help="periodic disturbance amplitude, deg/h (default 0: off)")
    g.add_argument("--periodic-period", type=float, default=d.periodic_period_s,
                   help=f"periodic disturbance period, s (default {d.periodic_period_s:g})")
    g.add_argument("--bias", type=float, default=d.bias_deg_h, help="constant bias, deg/h (default 0)")
    g.add_argument("--bandwidth", type=float, default=d.bandwidth_hz,
                   help=f"instrument bandwidth (Eq. 2 low pass), Hz; 0: none (default {d.bandwidth_hz:g})")


def model_from_args(args):
    from ..core.rawdata import RawModel
    try:
        return RawModel(arw_deg_sqrt_h=args.arw, bias_instability_deg_h=args.bias_instability,
                        rrw_deg_h_sqrt_h=args.rrw, drift_deg_h_per_h=args.drift,
                        thermal_deg_h_per_k=args.thermal, periodic_amp_deg_h=args.periodic_amp,
                        periodic_period_s=args.periodic_period, bias_deg_h=args.bias,
                        bandwidth_hz=args.bandwidth)
    except ValueError as exc:
        raise CommandError(f"invalid noise model: {exc}") from None


def run_synth(args):
    checks.positive(args.hours, "--hours")
    checks.positive(args.rate, "--rate")
    model = model_from_args(args)
    out = checks.new_bag(args.out, "--out", args.force)
    n = int(round(args.hours * 3600 * args.rate))
    checks.disk(n * BAG_BYTES_PER_SAMPLE, out,
                f"a {args.hours:g}-h record at {args.rate:g} Hz ({checks.format_count(n)} samples)",
                "a shorter record (--hours)")
    print(f"synthesising {args.hours:g} h at {args.rate:g} Hz ({n} samples, seed {args.seed}) -> {args.out}",
          file=sys.stderr)
    t0 = time.perf_counter()
    from ..bags import rawdata as rawbag
    info = rawbag.write_bag(args.out, model, args.rate, args.hours, args.seed, storage=args.format,
                             topic=args.topic, frame_id=args.frame_id, overwrite=args.force,
                             progress=Progress("synth", enabled=not args.quiet))
    el = time.perf_counter() - t0
    print(f"wrote {info['samples']} ComagnetometerSample messages on {args.topic} to {args.out} "
          f"({args.format}) in {el:.1f} s ({info['samples'] / el:.3g} samples/s)")
    print(f"random error (RMS after removing mean and linear trend): rate_x {info['rms_x_deg_h']:.4g} deg/h, "
          f"rate_y {info['rms_y_deg_h']:.4g} deg/h (model expectation {info['expected_rms_deg_h']:.4g} deg/h)")
    return 0


def run_info(args):
    from ..bags.reader import bag_topics
    checks.input_path(args.bag, "BAG")
    topics = bag_topics(args.bag)
    if not topics:
        print(f"{args.bag}: no topics")
    for name, info in sorted(topics.items()):
        print(f"{name}  {info.msgtype}  {info.count} messages")
    return 0
