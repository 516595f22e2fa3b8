"""Documented bounds of `simgen build`'s numeric options, checked before any work (by the CLI's
flag parser and again by simgen.pipeline.build.build). A leaf with no imports, so `simgen --help` stays
instant."""

SEED_MAX = 2**32 - 1

# option: (lowest, highest), both allowed
BUILD_LIMITS: dict[str, tuple[int, int]] = {
    "rooms": (1, 32),
    "seed": (0, SEED_MAX),
    "sequences": (1, 64),
    "frames": (2, 100_000),
    "fps": (1, 240),
    "stride": (1, 1000),
    "width": (64, 4096),
    "height": (48, 4096),
    "workers": (1, 64),
}
