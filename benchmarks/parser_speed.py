"""Frame parser throughput on mixed garbage and packets.

Target (issue 2): at least 1 MB/s through the pure-Python parser; the radio
carries about 5.8 kB/s. Prints MB/s for clean packets, for a noisy mix, and
for pure noise, each fed in radio-sized chunks.
"""

from __future__ import annotations

import random
import time

from emir_console import protocol as p


def make_stream(size_bytes: int, noise_share: float, seed: int = 1) -> bytes:
    rng = random.Random(seed)
    parts: list[bytes] = []
    total = 0
    while total < size_bytes:
        if rng.random() < noise_share:
            chunk = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 40)))
        elif rng.random() < 0.8:
            chunk = p.encode_status(
                [rng.randint(10, 80) for _ in range(6)],
                12.0,
                rng.randint(-100, 100),
                rng.randint(-100, 100),
                0,
                0,
                1,
                0,
                0,
                1,
                2,
            )
        else:
            chunk = p.move(rng.randint(-100, 100), rng.randint(-100, 100))
        parts.append(chunk)
        total += len(chunk)
    return b"".join(parts)


def measure(stream: bytes, chunk: int = 64, repeats: int = 3) -> tuple[float, int]:
    best = float("inf")
    frames = 0
    for _ in range(repeats):
        parser = p.FrameParser()
        t0 = time.perf_counter()
        for i in range(0, len(stream), chunk):
            frames_now = parser.feed(stream[i : i + chunk])
            frames += len(frames_now)
        best = min(best, time.perf_counter() - t0)
    return len(stream) / best / 1e6, frames // repeats


def main() -> None:
    size = 4_000_000
    for label, share in (("clean packets", 0.0), ("30% noise mix", 0.3), ("pure noise", 1.0)):
        stream = make_stream(size, share)
        mb_s, frames = measure(stream)
        print(f"{label:14s} {mb_s:6.2f} MB/s  ({frames} frames in {len(stream) / 1e6:.1f} MB)")
    print("target: >= 1.00 MB/s on the noisy mix")


if __name__ == "__main__":
    main()
