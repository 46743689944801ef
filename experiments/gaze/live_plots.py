"""Pictures of the live facilitator over one held-out stretch of a session: a timeline (who
speaks, whom the human facilitator looks at, whom each policy looks at) and a clip seen from
above (seats, who speaks, the human's and the robot's gaze rays)."""

from __future__ import annotations

import numpy as np

from data_prep.gaze.table import GazeTable, face_directions, to_world
from ibc_jax.io import atomic_write
from ibc_jax.tasks.gaze.session import SessionStream
from ibc_jax.tasks.gaze.session_metrics import looked_at_slots

SEAT_RADIUS_M = 1.2


def _window(stream: SessionStream, start_s: float, seconds: float) -> slice:
    first = int(round(start_s * stream.fps))
    first = min(max(first, 0), max(stream.num_frames - 1, 0))
    return slice(first, min(stream.num_frames, first + int(round(seconds * stream.fps))))


def timeline(stream: SessionStream, runs: dict, path: str, start_s: float = 0.0,
             seconds: float = 60.0) -> None:
    """`runs`: `{policy: {"pos": [T, 2], …}}` on `stream`; one row of coloured bars per
    participant slot looked at (grey: nobody), under a row per speaker."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w = _window(stream, start_s, seconds)
    t = np.arange(w.start, w.stop) / stream.fps
    slots = int(stream.present.max(0).sum())
    colours = plt.get_cmap("tab10")
    rows = [("human", stream.fac)] + [(p, r["pos"]) for p, r in runs.items()]
    fig, ax = plt.subplots(figsize=(12, 1.2 + 0.45 * (len(rows) + slots + 1)))
    y = 0
    labels = []
    for slot in range(slots):
        on = stream.speaking[w, slot + 1] > 0
        ax.fill_between(t, y, y + 0.8, where=on, color=colours(slot), step="post", lw=0)
        labels.append((y + 0.4, f"P{slot + 1} speaks"))
        y += 1
    on = stream.speaking[w, 0] > 0
    ax.fill_between(t, y, y + 0.8, where=on, color="black", step="post", lw=0)
    labels.append((y + 0.4, "facilitator speaks"))
    y += 1.5
    for name, traj in rows:
        who = looked_at_slots(traj, stream)[w]
        for slot in range(-1, slots):
            ax.fill_between(t, y, y + 0.8, where=who == slot, step="post", lw=0,
                            color="0.85" if slot < 0 else colours(slot))
        labels.append((y + 0.4, f"{name.replace('_', ' ')} looks at"))
        y += 1
    ax.set_yticks([v for v, _ in labels], [s for _, s in labels])
    ax.set_xlabel(f"time in {stream.name} (s)")
    ax.set_xlim(t[0], t[-1])
    ax.set_title("who speaks; whom the human and each policy look at (colour = participant, "
                 "grey = nobody)", fontsize=9)
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=90), binary=True)
    plt.close(fig)


def _ray_azimuths(table: GazeTable, traj: np.ndarray, frames: slice) -> np.ndarray:
    """World azimuths (rad) of the facilitator's gaze `traj [T, 2]` on `frames`."""
    az, el = face_directions(table)
    f = table.facilitator_person
    world_az, _ = to_world(traj[frames, 0], traj[frames, 1], az[frames, f], el[frames, f])
    return world_az


def clip_gif(stream: SessionStream, table: GazeTable, robot: dict, path: str,
             start_s: float = 0.0, seconds: float = 60.0, fps: float = 6.0) -> None:
    """The stretch from above at `fps` frames per second: the seats on their circle (filled
    while speaking), the human facilitator's gaze ray (black) and the robot's (red) from the
    facilitator's seat."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import PillowWriter

    w = _window(stream, start_s, seconds)
    step = max(int(round(stream.fps / fps)), 1)
    frames = range(w.start, w.stop, step)
    az, _ = face_directions(table)
    xy = lambda a, r=SEAT_RADIUS_M: (r * np.sin(a), r * np.cos(a))
    f = table.facilitator_person
    human = _ray_azimuths(table, stream.fac, slice(None))
    robot_az = _ray_azimuths(table, robot["pos"], slice(None))
    fig, ax = plt.subplots(figsize=(3.6, 3.6))
    writer = PillowWriter(fps=fps)
    with writer.saving(fig, path + ".tmp.gif", dpi=90):
        for k in frames:
            ax.clear()
            ax.set_xlim(-1.8, 1.8)
            ax.set_ylim(-1.8, 1.8)
            ax.set_aspect("equal")
            ax.axis("off")
            ax.add_patch(plt.Circle((0, 0), 0.05, color="0.5"))        # the camera
            for p in range(table.num_people):
                x, y = xy(az[k, p])
                talking = table.speaking is not None and table.speaking[k, p]
                ax.add_patch(plt.Circle((x, y), 0.14, fill=bool(talking),
                                        color="tab:red" if p == f else "tab:blue", lw=1.5))
            x0, y0 = xy(az[k, f])
            for a, colour, width in ((human[k], "black", 2.5), (robot_az[k], "tab:red", 1.5)):
                ax.plot([x0, x0 + 2.0 * np.sin(a)], [y0, y0 + 2.0 * np.cos(a)], color=colour,
                        lw=width)
            ax.set_title(f"{stream.name} {k / stream.fps:6.1f} s\nblack: human, red: robot",
                         fontsize=8)
            writer.grab_frame()
    plt.close(fig)
    import os

    os.replace(path + ".tmp.gif", path)
