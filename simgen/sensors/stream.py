"""The sensor stage of a build: one sequence's rendered frames through a sensor model, in order.

    stream = SensorStream(model, seed, sequence_index, camera.k, frame_dt)
    stream.resume_from(last_record)          # --resume: the state the last frame on disk left
    rgb, depth, info = stream.apply(i, frame.rgb, frame.depth, poses)

The noise of frame i is drawn from frame_rng(seed, sequence, i) alone, so a frame's noise does not
depend on --workers or on where a build was resumed. What carries over from frame to frame (the
colour camera's auto-exposure and white-balance state) goes into the frame's frames.jsonl record
as `sensor_state`, the state after that frame, which is what the next frame is exposed with; a
resumed build reads it back from the last complete frame. The velocity for motion blur is a
central difference of the sequence's own poses, `frame_dt` seconds apart.
"""

from __future__ import annotations

import numpy as np

from simgen.errors import UserError
from simgen.sensors import SensorModel, apply_sensor, frame_rng, frame_velocity
from simgen.sensors.colour import ColourState

STATE_KEY = "sensor_state"


class SensorStream:
    """One sequence's sensor: the model, where its noise comes from and the carried state."""

    def __init__(self, model: SensorModel, seed: int, sequence: int, k: np.ndarray,
                 frame_dt: float):
        self.model, self.seed, self.sequence = model, int(seed), int(sequence)
        self.k = np.asarray(k, dtype=np.float64)
        self.frame_dt = float(frame_dt)
        self.state: ColourState | None = None

    def resume_from(self, record: dict | None, where: str = "frames.jsonl") -> None:
        """Continue after the frame whose frames.jsonl record is `record` (None: from the start)."""
        if record is None or self.model.colour is None:
            self.state = None
            return
        raw = record.get(STATE_KEY)
        try:
            state = ColourState.from_dict(raw)
            ok = state.gain > 0 and len(state.wb) == 3 and all(g > 0 for g in state.wb) and \
                bool(np.all(np.isfinite([state.gain, *state.wb])))
        except (KeyError, TypeError, ValueError):
            ok = False
        if not ok:
            raise UserError(f"{where}: frame {record.get('index')}: {STATE_KEY}: {raw!r} is not "
                            "an exposure state (gain > 0, three white-balance gains > 0): pass "
                            "--overwrite to start over")
        self.state = state

    def apply(self, index: int, rgb: np.ndarray, depth_m: np.ndarray, poses: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, dict]:
        """Frame `index` through the sensor: (rgb uint8, depth float32 metres, extra fields of
        its frames.jsonl record)."""
        velocity = frame_velocity(poses, index, self.frame_dt)
        rgb, depth, self.state = apply_sensor(self.model, rgb, depth_m, self.k,
                                              frame_rng(self.seed, self.sequence, index),
                                              self.state, dt=self.frame_dt, velocity=velocity)
        info = {} if self.state is None else {STATE_KEY: self.state.to_dict()}
        return rgb, depth, info


def sensor_of_scene(scene: dict) -> SensorModel:
    """The sensor model a scene.json's resolved config names ([sensor] of its preset; ideal for
    scenes built before sensors were recorded), parameters checked."""
    from simgen.config import SensorConfig
    from simgen.options import load_options

    section = scene["config"]["preset"].get("sensor", {})
    return load_options(SensorConfig, section, where="scene.json: config.preset.sensor").model()
