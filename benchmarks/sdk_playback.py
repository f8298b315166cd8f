"""Time Microsoft's playback (pyk4a-bundle) over a recording; run by bench_kinect_read.py.

Runs in its own virtual environment (pyk4a-bundle needs numpy<2), so it imports nothing of
touchrig. Usage: ``SDK_PYTHON sdk_playback.py RECORDING.mkv REPEAT``; prints one JSON line:
the best wall and CPU times of a pass in seconds, minor page faults of that pass, captures,
IMU samples and a digest of the first capture's depth, IR and colour bytes and device timestamps.
"""

import hashlib
import json
import resource
import sys
import time

from pyk4a import PyK4APlayback


def one_pass(path: str) -> tuple[int, int, str]:
    pb = PyK4APlayback(path)
    pb.open()
    n = imu = touched = 0
    digest = ""
    try:
        while True:
            try:
                cap = pb.get_next_capture()
            except EOFError:
                break
            d, ir, c = cap.depth, cap.ir, cap.color
            # the same touch as the reader's side: one depth and IR pixel, one colour byte
            touched += sum(int(a.flat[0]) for a in (d, ir, c) if a is not None)
            if n == 0:
                h = hashlib.sha256()
                for a in (d, ir, c):
                    if a is not None:
                        h.update(a.astype(a.dtype.newbyteorder("<")).tobytes())
                h.update(str((cap.depth_timestamp_usec, cap.color_timestamp_usec)).encode())
                digest = h.hexdigest()
            n += 1
        pb.seek(0)
        while True:
            try:
                pb.get_next_imu_sample()
            except EOFError:
                break
            imu += 1
    finally:
        pb.close()
    return n, imu, digest


def main() -> None:
    path, repeat = sys.argv[1], int(sys.argv[2])
    best, faults, cpu = float("inf"), 0, float("inf")
    n = imu = 0
    digest = ""
    for _ in range(repeat):
        f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        t0, c0 = time.perf_counter(), time.process_time()
        n, imu, digest = one_pass(path)
        t = time.perf_counter() - t0
        cpu = min(cpu, time.process_time() - c0)
        if t < best:
            best, faults = t, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
    print(json.dumps({"seconds": best, "cpu_seconds": cpu, "minflt": faults, "captures": n,
                      "imu": imu, "digest": digest}))


if __name__ == "__main__":
    main()
