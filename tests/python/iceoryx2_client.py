"""A third-party railquake client written with the official iceoryx2 Python binding.

Publishes a train report (train 42, 350 km/h) and a 2 Hz lateral sine of 50 Gal on sensor 1 into
<prefix>/train and <prefix>/accel with the ABI v1 layouts of the README, notifies the event services
of the same names, and prints every BrakeAlarm telegram (ABI v2) it receives on <prefix>/alarm as one
JSON line, with "crc_ok" telling whether its CRC-32 (zlib.crc32 of the first 68 bytes) matches.

Usage: iceoryx2_client.py PREFIX
"""

import ctypes
import json
import math
import sys
import time
import zlib

import iceoryx2 as iox2


class AccelSample(ctypes.Structure):
    _fields_ = [
        ("t_ns", ctypes.c_uint64),
        ("sensor_id", ctypes.c_uint32),
        ("seq", ctypes.c_uint32),
        ("accel_gal", ctypes.c_float * 3),
        ("status", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "AccelSample"


class TrainReport(ctypes.Structure):
    _fields_ = [
        ("t_ns", ctypes.c_uint64),
        ("position_m", ctypes.c_double),
        ("train_id", ctypes.c_uint32),
        ("speed_kmh", ctypes.c_float),
        ("flags", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "TrainReport"


class BrakeAlarm(ctypes.Structure):
    _fields_ = [
        ("t_ns", ctypes.c_uint64),
        ("sample_t_ns", ctypes.c_uint64),
        ("episode_id", ctypes.c_uint64),
        ("train_id", ctypes.c_uint32),
        ("sensor_id", ctypes.c_uint32),
        ("level", ctypes.c_uint32),
        ("state", ctypes.c_uint32),
        ("pga_gal", ctypes.c_float),
        ("threshold_gal", ctypes.c_float),
        ("speed_kmh", ctypes.c_float),
        ("cause", ctypes.c_uint32),
        ("seq", ctypes.c_uint32),
        ("kind", ctypes.c_uint32),
        ("active_alarms", ctypes.c_uint32),
        ("crc32", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "BrakeAlarm"


def main() -> int:
    prefix = sys.argv[1]
    iox2.set_log_level(iox2.LogLevel.Error)
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)

    def service(name, payload):
        # Default QoS on purpose: a client that opens with defaults must succeed.
        return node.service_builder(iox2.ServiceName.new(f"{prefix}/{name}")).publish_subscribe(payload).open_or_create()

    def event(name):
        return node.service_builder(iox2.ServiceName.new(f"{prefix}/{name}")).event().open_or_create()

    accel_pub = service("accel", AccelSample).publisher_builder().create()
    train_pub = service("train", TrainReport).publisher_builder().create()
    alarm_sub = service("alarm", BrakeAlarm).subscriber_builder().create()
    accel_ev = event("accel").notifier_builder().create()
    train_ev = event("train").notifier_builder().create()

    alarms = []

    def drain():
        while True:
            s = alarm_sub.receive()
            if s is None:
                return
            a = s.payload().contents
            d = {f: getattr(a, f) for f, _ in BrakeAlarm._fields_}
            d["crc_ok"] = zlib.crc32(bytes(a)[:68]) == a.crc32
            alarms.append(d)

    for i in range(300):
        now = time.time_ns()
        if i % 10 == 0:
            r = train_pub.loan_uninit().write_payload(
                TrainReport(t_ns=now, position_m=1000.0, train_id=42, speed_kmh=350.0, flags=1, reserved=0)
            )
            r.send()
            train_ev.notify()
        y = 50.0 * math.sin(2.0 * math.pi * 2.0 * i / 100.0)
        acc = (ctypes.c_float * 3)(0.01 * (i % 7), y, 980.0)
        s = accel_pub.loan_uninit().write_payload(AccelSample(t_ns=now, sensor_id=1, seq=i, accel_gal=acc, status=0))
        s.send()
        accel_ev.notify()
        drain()
        time.sleep(0.002)
    deadline = time.time() + 2.0
    while time.time() < deadline:
        drain()
        time.sleep(0.01)
    for a in alarms:
        print(json.dumps(a))
    return 0


if __name__ == "__main__":
    sys.exit(main())
