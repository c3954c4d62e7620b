"""Synthetic comagnetometer raw data (core/rawdata.py) written as a bag of ComagnetometerSample."""

from collections.abc import Callable
from pathlib import Path

import numpy as np
import yaml

from ..core import rawdata, units
from . import typestore as tsm
from .cdr import StampedEncoder
from .writer import BagWriter


def write_bag(path: str | Path, model: rawdata.RawModel | None = None, rate: float = rawdata.DEFAULT_RATE_HZ,
              duration_h: float = rawdata.DEFAULT_DURATION_H, seed: int = 1, *, storage: str = "mcap",
              topic: str = "/comag/raw", frame_id: str = "comag_polar", start_ns: int = rawdata.START_NS,
              overwrite: bool = False, progress: Callable[[float], None] | None = None) -> dict:
    """Synthesise a record and write it as a rosbag2 bag of ComagnetometerSample messages.

    Header stamps and log times: ``start_ns`` + (k + 1) dt.  The bag's
    ``custom_data`` holds the calibration (``space_stable_ins.calibration``)
    and the model with its seed (``space_stable_ins.synth``), YAML.  Returns a
    dict with the sample count and the measured detrended RMS of both
    channels (deg/h).  ``progress(fraction)`` is called once per block.
    """
    model = model or rawdata.RawModel()
    store = tsm.get_typestore()
    enc = StampedEncoder(store, tsm.COMAG_SAMPLE, frame_id)
    if list(enc.fields) != list(tsm.COMAG_FIELDS):
        raise RuntimeError(f"msg_defs/ComagnetometerSample.msg fields {enc.fields} changed; update COMAG_FIELDS")
    n_total = round(duration_h * units.HOUR * rate)
    acc = rawdata.RmsAccumulator(2)
    with BagWriter(path, storage, typestore=store, overwrite=overwrite) as bag:
        conn = bag.add_topic(topic, tsm.COMAG_SAMPLE)
        bag.set_custom_data("space_stable_ins.calibration", yaml.safe_dump(model.cell.calibration().as_dict()))
        meta = {"model": model.as_dict(), "rate_hz": float(rate), "duration_h": float(duration_h),
                "seed": int(seed), "topic": topic, "frame_id": frame_id,
                "expected_rms_deg_h": rawdata.expected_rms(model, rate, duration_h)}
        bag.set_custom_data("space_stable_ins.synth", yaml.safe_dump(meta, sort_keys=False))
        step_ns = 1e9 / rate
        for blk in rawdata.generate(model, rate, duration_h, seed):
            stamps = start_ns + np.rint((blk["k"] + 1) * step_ns).astype(np.int64)
            values = np.stack([blk[f] for f in tsm.COMAG_FIELDS], axis=-1)
            bag.write_block(conn, stamps, enc.encode(stamps, values))
            acc.add(blk["t"], np.stack([blk["rate_x"], blk["rate_y"]], -1))
            if progress is not None:
                progress(min(1.0, (blk["k"][-1] + 1) / n_total))
    rms = acc.rms() / units.DEG_PER_HOUR
    return {"path": str(path), "samples": n_total, "rate_hz": float(rate), "duration_h": float(duration_h),
            "rms_x_deg_h": float(rms[0]), "rms_y_deg_h": float(rms[1]),
            "expected_rms_deg_h": rawdata.expected_rms(model, rate, duration_h)}
