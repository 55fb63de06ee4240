"""Independent miniSEED files and their expected content, for tests/mseed_obspy.rs.

Usage: write_mseed.py OUT_DIR

Writes into OUT_DIR:
- quake_v2.mseed: miniSEED 2 written by ObsPy (HNE, HNN float64; HNZ int32 counts, Steim-2),
- quake_v3.mseed: the same samples as miniSEED 3 written by simplemseed (a pure-Python writer;
  ObsPy 1.5 does not write miniSEED 3),
- expected.json: for those files and for miniSEED test files shipped inside ObsPy
  (obspy/io/mseed/tests/data/), every trace as ObsPy (or, for v3, simplemseed) reads it: id,
  channel, start time in ns, sampling rate, samples, and whether a channel has several segments.
"""

import json
import os
import sys

import numpy as np
import obspy
from obspy import Stream, Trace, UTCDateTime
import simplemseed

START = UTCDateTime("2024-03-05T12:34:56.1234Z")
RATE_HZ = 100.0
N = 2000


def signals():
    """Deterministic accelerations: a 2 Hz / 3 Hz / 5 Hz burst, m/s² (float64), and counts."""
    t = np.arange(N) / RATE_HZ
    env = np.exp(-((t - 8.0) / 3.0) ** 2)
    hne = 1.5 * env * np.sin(2 * np.pi * 2.0 * t)
    hnn = -0.9 * env * np.sin(2 * np.pi * 3.0 * t + 0.4)
    # Vertical in counts of a sensor with 418675 counts per m/s² (a 2 g Episensor on 24 bits).
    hnz = np.round(418675.0 * 0.6 * env * np.sin(2 * np.pi * 5.0 * t)).astype(np.int32)
    return {"HNE": hne, "HNN": hnn, "HNZ": hnz}


def describe(stream):
    traces = []
    ids = [tr.id for tr in stream]
    for tr in stream:
        data = tr.data
        traces.append(
            {
                "id": tr.id,
                "channel": tr.stats.channel,
                "start_ns": int(tr.stats.starttime.ns),
                "sample_rate_hz": float(tr.stats.sampling_rate),
                "integer": bool(np.issubdtype(data.dtype, np.integer)),
                "samples": [int(x) for x in data] if np.issubdtype(data.dtype, np.integer)
                else [float(x) for x in data],
                "segments": ids.count(tr.id),
            }
        )
    return traces


def write_v2(path, sig):
    st = Stream()
    for cha, data in sig.items():
        tr = Trace(data=data)
        tr.stats.network, tr.stats.station, tr.stats.location, tr.stats.channel = "XX", "RQ", "00", cha
        tr.stats.starttime = START
        tr.stats.sampling_rate = RATE_HZ
        enc = "STEIM2" if data.dtype == np.int32 else "FLOAT64"
        st.append(tr)
        tr.stats.mseed = {"encoding": enc}
    st.write(path, format="MSEED", reclen=512)


def write_v3(path, sig):
    """One record per 500 samples per channel, written by simplemseed."""
    dt = START.datetime
    with open(path, "wb") as f:
        for cha, data in sig.items():
            for off in range(0, N, 500):
                chunk = data[off : off + 500]
                t = START + off / RATE_HZ
                h = simplemseed.MSeed3Header()
                h.year = t.year
                h.dayOfYear = t.julday
                h.hour, h.minute, h.second = t.hour, t.minute, t.second
                h.nanosecond = t.ns % 1_000_000_000
                h.sampleRatePeriod = RATE_HZ
                h.publicationVersion = 1
                ident = f"FDSN:XX_RQ_00_{cha[0]}_{cha[1]}_{cha[2]}"
                rec = simplemseed.MSeed3Record(h, ident, chunk)
                f.write(rec.pack())
    del dt


def main():
    out = sys.argv[1]
    os.makedirs(out, exist_ok=True)
    sig = signals()
    v2 = os.path.join(out, "quake_v2.mseed")
    v3 = os.path.join(out, "quake_v3.mseed")
    write_v2(v2, sig)
    write_v3(v3, sig)
    expected = {v2: describe(obspy.read(v2)), v3: None}
    # The v3 file's expected content is the generated signal itself (simplemseed wrote it; ObsPy
    # cannot read miniSEED 3): the same traces as the v2 file.
    expected[v3] = expected[v2]
    data_dir = os.path.join(os.path.dirname(obspy.__file__), "io", "mseed", "tests", "data")
    for name in [
        "test.mseed",
        "steim2.mseed",
        "two_channels.mseed",
        "gaps.mseed",
        "BW.BGLD.__.EHE.D.2008.001.first_10_records",
        "CH.BALST..LH_two_channels",
        "1T_MONN_00_EDH.mseed",
        "timingquality.mseed",
        "reclen_1024_without_sequence_numbers.mseed",
    ]:
        p = os.path.join(data_dir, name)
        expected[p] = describe(obspy.read(p, format="MSEED"))
    with open(os.path.join(out, "expected.json"), "w") as f:
        json.dump(expected, f)
    print(json.dumps({k: [(t["id"], len(t["samples"]), t["segments"]) for t in v] for k, v in expected.items()}))


if __name__ == "__main__":
    main()
