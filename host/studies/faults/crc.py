"""What the E2E CRC lets through: exhaustive counts of undetected bit-error patterns.

The CRC-8 of the profile (:mod:`dbc.e2e`) is affine in the frame's bits: a
pattern of flipped bits is missed for every frame or for none.  So one
frame per length, every pattern of a given number of bits, gives the exact
count; ``benchmarks/faults.py`` and tests/host/studies/faults/test_fault_behaviour.py set it
beside 2^-8 (a random 8-bit check) and beside the rate measured on the bench.
"""

from __future__ import annotations

from itertools import combinations

from dbc import e2e


def undetected_patterns(data_id: int, length: int, weight: int) -> tuple[int, int]:
    """(patterns of ``weight`` flipped bits the CRC misses, all such patterns) for one frame."""
    return missed_in_frames(data_id, length, (weight,), 1)


def missed_in_frames(
    data_id: int, length: int, weights: tuple[int, ...], frames: int
) -> tuple[int, int]:
    """(patterns missed, patterns tried): every pattern of each weight, on ``frames`` random frames.

    The code is affine, so one frame would do; several make it plain.
    """
    import random

    rng = random.Random(data_id)
    missed = total = 0
    for _ in range(frames):
        frame = bytearray(rng.getrandbits(8) for _ in range(length))
        e2e.protect(data_id, frame, rng.randrange(16))
        for weight in weights:
            for bits in combinations(range(8 * length), weight):
                bad = bytearray(frame)
                for b in bits:
                    bad[b // 8] ^= 1 << (b % 8)
                total += 1
                missed += e2e.check(data_id, bad)
    return missed, total
