"""The live facilitator as a component a robot plugs in: one exported directory, one object.

    fac = Facilitator.load("runs/live/export/teacher")          # compiled here, not at step 1
    fac.reset(seats={"anna": {"azimuth": 1.57}, "ben": {"azimuth": 3.14}},
              robot={"azimuth": 0.0})
    command = fac.step({"stamp": 0.0, "persons": [{"id": "anna", "is_speaking": True}]})
    # {"stamp": 0.0, "yaw": …, "pitch": …, "target_id": "anna" | None, "state": "fixating"}

An export (`facilitator_export.export`) holds everything acting needs: the agent's config and state
(`state.msgpack`; for an ensemble of `members` trained agents, `agents.ensemble`, their
stacked state), for a `"hazard"` target the *when* model's too (`when.msgpack`), the
`live.LiveConfig` (frame rate, executor, shift timing) and the input layout, in
`facilitator.json` with a format version. `load` rebuilds the agents, restores their states
and compiles one tick (`live.tick`) ahead of time for batch 1.

Frames. Positions are directions seen from the 360° camera at the table's centre: `azimuth`
(rad, + to the right in the equirectangular image), `elevation` (rad, + up); `seats` place the
participants, `robot` the robot's own head; a person's `face` in an observation (optional)
overrides its seat for that frame (people move). The command is the robot's head direction in
its own frame: yaw, pitch (rad) relative to the line from its head to the table's centre
(0, 0 = the centre; yaw > 0 toward the robot's right, pitch > 0 up), the convention the
policy was trained in. A person's `gaze` (optional) is given in the same face-relative
convention (what L2CS-Net outputs for a face crop).

`facilitator_stream.stream_commands` runs a facilitator over JSON lines (the schema of
docs/live.md; `experiments.gaze.live` is its command line).

Time. `step` takes observations at any rate: the policy ticks at its own `fps`, each tick on
the latest observation (`stamp`, s, non-decreasing); an observation between two ticks only
updates what the next tick sees, one after a gap runs the ticks due (at most one second's).
Speech timers and the head's state persist from step to step; `reset` starts a new session.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from ibc_jax import geometry
from ibc_jax.tasks.gaze import live, metrics, selectors
from ibc_jax.tasks.gaze.episodes import MAX_PARTICIPANTS
from ibc_jax.tasks.gaze.facilitator_export import FacilitatorError, load_export

MAX_CATCH_UP_S = 1.0


def _finite(value, where: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise FacilitatorError(f"field '{where}': not a number ({value!r})") from None
    if not math.isfinite(x):
        raise FacilitatorError(f"field '{where}': must be a finite number, got {value!r}")
    return x


def _direction(d, where: str) -> tuple[float, float]:
    if not isinstance(d, Mapping) or "azimuth" not in d:
        raise FacilitatorError(f"field '{where}': needs 'azimuth' (and optionally "
                               "'elevation'), rad")
    return _finite(d["azimuth"], f"{where}.azimuth"), _finite(d.get("elevation", 0.0),
                                                              f"{where}.elevation")


class Facilitator:
    """A loaded facilitator (module doc). `step` is not thread-safe; one per robot."""

    def __init__(self, meta: dict, agent, agent_state, cfg: live.LiveConfig, seed: int = 0,
                 when: tuple | None = None):
        self.meta, self.agent, self.agent_state, self.cfg = meta, agent, agent_state, cfg
        self.label = meta.get("label", "")
        self._key = jax.random.key(seed)
        # What the tick runs: the selector of `agent` (and of the *when* model), a function of
        # `selector_state` (a pytree: one compilation for any trained state).
        self.selector_fn = selector_fn = selectors.learned_selector(
            agent, None if when is None else when[0], cfg)
        self.selector_state = states = (agent_state if when is None
                                        else {"where": agent_state, "when": when[1]})

        def one_tick(astate, state, obs, key):
            return live.tick(cfg, selector_fn(astate), state, obs, key)

        def start(astate, pos, obs, key):
            return live.reset(cfg, selector_fn(astate), pos, obs, key)

        obs0 = self._obs(np.zeros((MAX_PARTICIPANTS, 2)), np.zeros(MAX_PARTICIPANTS),
                         np.zeros((MAX_PARTICIPANTS, 2)), np.zeros(MAX_PARTICIPANTS),
                         np.zeros(MAX_PARTICIPANTS + 1))
        pos0 = jnp.zeros(2, jnp.float32)
        # Compiled now: the first step of a session runs at the speed of every other one.
        self._start = jax.jit(start).lower(states, pos0, obs0, self._key).compile()
        state0 = self._start(states, pos0, obs0, self._key)
        self._tick = jax.jit(one_tick).lower(states, state0, obs0, self._key).compile()
        self.reset({})

    @classmethod
    def load(cls, path: str, seed: int = 0) -> Facilitator:
        meta, agent, state, cfg, when = load_export(path)
        return cls(meta, agent, state, cfg, seed, when)

    @staticmethod
    def _obs(faces, present, gaze, gaze_valid, speaking) -> live.LiveObs:
        f32 = lambda x: jnp.asarray(np.asarray(x, np.float32))
        return live.LiveObs(faces=f32(faces), present=f32(present), participants=f32(gaze),
                            gaze_valid=f32(gaze_valid), speaking=f32(speaking))

    # -- session ---------------------------------------------------------------------------
    def reset(self, seats: Mapping, robot: Mapping | None = None, head=None) -> None:
        """A new session: `seats` `{person id: {"azimuth", "elevation"}}` (rad, seen from the
        camera; at most 5), `robot` the robot's head (default azimuth 0, elevation 0), `head`
        its current (yaw, pitch) (default: toward the table's centre)."""
        if len(seats) > MAX_PARTICIPANTS:
            raise FacilitatorError(f"seats: {len(seats)} participants, at most "
                                   f"{MAX_PARTICIPANTS}")
        self.robot = _direction(robot or {"azimuth": 0.0}, "robot")
        self.slots: list[str | None] = [None] * MAX_PARTICIPANTS
        self.seats: dict[str, tuple[float, float]] = {}
        for pid, d in seats.items():
            self._slot(str(pid), _direction(d, f"seats.{pid}"))
        self.head = np.zeros(2) if head is None else np.asarray(head, float)
        self._state = None
        self._stamp0 = None
        self._last_stamp = None
        self._ticks = 0
        self._command = None

    def _slot(self, pid: str, seat=None) -> int:
        if pid in self.slots:
            return self.slots.index(pid)
        if None not in self.slots:
            raise FacilitatorError(f"person {pid!r}: no free slot (at most {MAX_PARTICIPANTS} "
                                   f"participants: {[s for s in self.slots]})")
        slot = self.slots.index(None)
        self.slots[slot] = pid
        if seat is not None:
            self.seats[pid] = seat
        return slot

    def observe(self, obs: Mapping) -> live.LiveObs:
        """The `LiveObs` of one observation (module doc); `FacilitatorError` names a bad
        field."""
        if not isinstance(obs, Mapping):
            raise FacilitatorError("an observation must be a JSON object")
        persons = obs.get("persons", [])
        if not isinstance(persons, list):
            raise FacilitatorError("field 'persons': must be a list")
        az = np.zeros(MAX_PARTICIPANTS + 1)
        el = np.zeros(MAX_PARTICIPANTS + 1)
        az[0], el[0] = self.robot
        present = np.zeros(MAX_PARTICIPANTS)
        gaze = np.zeros((MAX_PARTICIPANTS, 2))
        gaze_ok = np.zeros(MAX_PARTICIPANTS)
        speaking = np.zeros(MAX_PARTICIPANTS + 1)
        speaking[0] = float(bool(obs.get("robot_is_speaking", False)))
        for i, p in enumerate(persons):
            where = f"persons[{i}]"
            if not isinstance(p, Mapping) or "id" not in p:
                raise FacilitatorError(f"field '{where}.id': missing")
            pid = str(p["id"])
            face = _direction(p["face"], f"{where}.face") if p.get("face") is not None else None
            if face is None and pid not in self.seats:
                raise FacilitatorError(f"field '{where}.face': person {pid!r} has no seat: "
                                       "give its face direction or a seat at reset")
            slot = self._slot(pid, face)
            az[slot + 1], el[slot + 1] = face if face is not None else self.seats[pid]
            present[slot] = 1.0
            if "is_speaking" not in p:
                raise FacilitatorError(f"field '{where}.is_speaking': missing")
            speaking[slot + 1] = float(bool(p["is_speaking"]))
            g = p.get("gaze")
            if g is not None:
                if not isinstance(g, Mapping):
                    raise FacilitatorError(f"field '{where}.gaze': needs 'yaw' and 'pitch'")
                gaze[slot] = (_finite(g.get("yaw"), f"{where}.gaze.yaw"),
                              _finite(g.get("pitch"), f"{where}.gaze.pitch"))
                gaze_ok[slot] = 1.0
        angles = geometry.look_from(az[0], el[0], az[1:], el[1:])  # robot → each slot
        faces = np.where(present[:, None] > 0, angles, 0.0)
        return self._obs(faces, present, gaze, gaze_ok, speaking)

    def step(self, obs: Mapping) -> dict:
        """The head command for observation `obs` (module doc): `{"stamp", "yaw", "pitch",
        "target_id", "state"}`. `FacilitatorError` names a bad field or a stamp going back;
        the state is then unchanged."""
        stamp = _finite(obs.get("stamp") if isinstance(obs, Mapping) else None, "stamp")
        if self._last_stamp is not None and stamp < self._last_stamp:
            raise FacilitatorError(f"field 'stamp': {stamp} s is before the previous "
                                   f"observation's {self._last_stamp} s")
        o = self.observe(obs)
        if self._state is None:
            self._stamp0 = stamp
            self._state = self._start(self.selector_state, jnp.asarray(self.head, jnp.float32), o,
                                      jax.random.fold_in(self._key, 2**31))
        # A tick is due at each 1 / fps from the first stamp (to a thousandth of a frame:
        # stamps come rounded).
        due = int(math.floor((stamp - self._stamp0) * self.cfg.fps + 1e-3)) + 1 - self._ticks
        due = min(due, int(MAX_CATCH_UP_S * self.cfg.fps))
        for _ in range(max(due, 0)):
            self._state, out = self._tick(self.selector_state, self._state, o,
                                          jax.random.fold_in(self._key, self._ticks))
            self._ticks += 1
            self._command = out
        self._last_stamp = stamp
        return self.command(stamp, o)

    def command(self, stamp: float, o: live.LiveObs) -> dict:
        """The last tick's command as plain data (the head before the first tick)."""
        if self._command is None:
            pos, target, shifting = self.head, self.head, False
        else:
            pos, target = np.asarray(self._command.pos), np.asarray(self._command.target)
            shifting = bool(self._command.shifting)
        slot = int(metrics.looked_at(target, np.asarray(o.faces), np.asarray(o.present) > 0))
        return {"stamp": stamp, "yaw": float(pos[0]), "pitch": float(pos[1]),
                "target_id": self.slots[slot] if slot >= 0 else None,
                "state": "shifting" if shifting else "fixating"}


