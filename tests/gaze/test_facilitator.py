"""The live facilitator as a component (`ibc_jax.tasks.gaze.facilitator`) and its stream
interface (`experiments.gaze.live`, `data_prep.gaze.stream_replay`): export → load → the same
commands as the whole-session scan, the CLI the same as the Python API, no reading of the
future, bad input named line by line, bounded memory."""

import io
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from data_prep.gaze.replay import observation_lines
from data_prep.gaze.simulator import SimConfig, simulate_session
from data_prep.gaze.windows import session_stream
from ibc_jax import configs
from ibc_jax.normalizers import fit_normalization
from ibc_jax.tasks.gaze import live, teacher
from ibc_jax.tasks.gaze.facilitator import Facilitator
from ibc_jax.tasks.gaze.facilitator_export import FacilitatorError, export
from ibc_jax.tasks.gaze.facilitator_stream import replay_observations
from ibc_jax.tasks.gaze.facilitator_stream import stream_commands as stream
from ibc_jax.training import TrainConfig, train

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _train(agent_name, data, overrides):
    c = configs.base_config(agent_name)
    c.network.width = 16
    for key, value in overrides.items():
        configs.set_dotted(c, key, value, "test")
    agent = configs.make_agent(c, live.LIVE_LAYOUT.dim, data["action"].shape[1])
    act = data["action"]
    norm = fit_normalization(data["observation"], act, act.min(0), act.max(0),
                             agent.action_norm)
    state, _ = train(agent, agent.init(jax.random.key(0), norm), data,
                     TrainConfig(num_steps=100, batch_size=64, log_every=50,
                                 checkpoint_every=0), progress=False)
    return c, agent, state


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A small IBC selector (uniform candidates, drawn with softmax(−E)) and an MSE one,
    trained 100 steps on a simulated session, exported; and another session to replay."""
    table, _ = simulate_session(SimConfig(num_people=4, num_frames=1800), seed=2)
    other, _ = simulate_session(SimConfig(num_people=4, num_frames=600), seed=9, name="other")
    cfg = live.LiveConfig(target="fixation_ahead", lookahead_frames=1, min_dwell_s=0.3)
    s = session_stream(table)
    data = {"observation": teacher.teacher_features(cfg, s).astype(np.float32),
            "action": teacher.fixation_targets(s, 1).astype(np.float32)}
    c, agent, state = _train("ibc", data, {
        "ibc.fraction_langevin": 0.0, "ibc.num_counter_examples": 16,
        "gradient_penalty.enabled": False, "inference.sampler": "uniform",
        "inference.num_action_samples": 64, "inference.sample_temperature": 1.0})
    root = tmp_path_factory.mktemp("export")
    path = export(str(root / "fac"), configs.operative(c), state, cfg, label="teacher",
                  trained_on=[table.name])
    mc, magent, mstate = _train("mse", data, {})
    mse_path = export(str(root / "mse"), configs.operative(mc), mstate, cfg, label="teacher")
    return path, other, agent, state, cfg, mse_path


@pytest.fixture(scope="module")
def hazard_export(tmp_path_factory, exported):
    """The *when* / *where* facilitator (`target = "hazard"`): an MSE *when* model of the
    shift starts and an IBC *where* model of the next landing point, 100 steps each."""
    table, _ = simulate_session(SimConfig(num_people=4, num_frames=1800), seed=2)
    cfg = live.LiveConfig(target="hazard", where_frames=6, launch_rad=0.05, min_dwell_s=0.0)
    s = session_stream(table)
    feats = teacher.teacher_features(cfg, s).astype(np.float32)
    labels, usable = teacher.training_targets(cfg, s)
    starts, ok = teacher.shift_starts(s)
    c, _, state = _train("ibc", {"observation": feats[usable],
                                 "action": labels[usable].astype(np.float32)}, {
        "ibc.fraction_langevin": 0.0, "ibc.num_counter_examples": 16,
        "gradient_penalty.enabled": False, "inference.sampler": "uniform",
        "inference.num_action_samples": 64, "inference.sample_temperature": 1.0})
    wc, _, wstate = _train("mse", {"observation": feats[ok], "action": starts[ok]}, {})
    path = export(str(tmp_path_factory.mktemp("hazard") / "fac"), configs.operative(c), state,
                  cfg, label="teacher", when=(configs.operative(wc), wstate))
    return path, cfg


def _commands(fac, lines):
    out = io.StringIO()
    code = stream(fac, lines, out, err=io.StringIO())
    return code, [json.loads(line) for line in out.getvalue().splitlines()]


def test_the_runtime_gives_the_whole_session_scans_commands(exported, hazard_export):
    """Stepped one observation at a time, the runtime commands what the jitted scan over the
    whole session does with the same observations (a deterministic MSE selector: to float
    precision on every frame; the stochastic IBC one: until the first draw that float noise
    tips)."""
    path, other, agent, state, cfg, mse_path = exported
    hazard_path, hazard_cfg = hazard_export
    for p, first, want in ((mse_path, None, cfg), (path, 30, cfg),
                           (hazard_path, 30, hazard_cfg)):
        fac = Facilitator.load(p)
        assert fac.label == "teacher" and fac.cfg == want
        lines = list(observation_lines(other))
        code, cmds = _commands(fac, lines)
        assert code == 0 and len(cmds) == other.num_frames
        head, obs = replay_observations(Facilitator.load(p), lines)
        scan = live.session_runner(fac.cfg, fac.selector_fn)(
            fac.selector_state, session_stream(other), jax.random.key(0), start=head, obs=obs)
        got = np.array([[c["yaw"], c["pitch"]] for c in cmds])
        close = np.all(np.abs(got[:-1] - scan["pos"][1:]) < 1e-4, axis=-1)
        if first is None:
            assert close.all()
            assert scan["launched"].sum() >= 3 and {c["state"] for c in cmds} == {
                "fixating", "shifting"}
        else:
            assert close[:first].all(), np.flatnonzero(~close)[:3]
        assert all(c["target_id"] in (None, "p1", "p2", "p3") for c in cmds)


@pytest.mark.parametrize("which", ["fixation_ahead", "hazard"])
def test_the_cli_gives_the_python_apis_commands(exported, hazard_export, tmp_path, which):
    path, other, *_ = exported
    path = path if which == "fixation_ahead" else hazard_export[0]
    lines = list(observation_lines(other, start_s=2.0, seconds=4.0))
    (tmp_path / "in.jsonl").write_text("\n".join(lines) + "\n")
    r = subprocess.run([sys.executable, "-m", "experiments.gaze.live", f"--facilitator={path}",
                        f"--input={tmp_path / 'in.jsonl'}", f"--output={tmp_path / 'out.jsonl'}"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300,
                       env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert r.returncode == 0, r.stderr[-2000:]
    cli = [json.loads(line) for line in (tmp_path / "out.jsonl").read_text().splitlines()]
    _, api = _commands(Facilitator.load(path), lines)
    assert cli == api and len(api) == 120


def test_the_facilitator_never_reads_the_future(exported):
    """Changing every observation after frame 120 leaves every command up to it unchanged."""
    path, other, *_ = exported
    lines = list(observation_lines(other, seconds=8.0))
    changed = lines[:122] + [json.dumps({**json.loads(x), "persons": [
        {**p, "is_speaking": not p["is_speaking"], "face": {"azimuth": 0.5, "elevation": 0.2}}
        for p in json.loads(x)["persons"]]}) for x in lines[122:]]
    _, a = _commands(Facilitator.load(path), lines)
    _, b = _commands(Facilitator.load(path), changed)
    assert a[:121] == b[:121] and a != b


@pytest.mark.parametrize("bad, message", [
    ("not json", "line 3: not JSON"),
    ('{"persons": []}', "line 3: field 'stamp'"),
    ('{"stamp": 0.05, "persons": [{"id": "p1"}]}', "line 3: field 'persons[0].is_speaking': "
                                                   "missing"),
    ('{"stamp": 0.05, "persons": [{"id": "p1", "is_speaking": false, "gaze": {"yaw": NaN, '
     '"pitch": 0}}]}', "line 3: field 'persons[0].gaze.yaw': must be a finite number"),
    ('{"stamp": -1.0, "persons": []}', "line 3: field 'stamp': -1.0 s is before"),
    ('{"stamp": 0.05, "persons": [{"id": "zed", "is_speaking": true}]}',
     "line 3: field 'persons[0].face': person 'zed' has no seat"),
])
def test_bad_input_is_named_and_the_last_command_held(exported, bad, message):
    path, other, *_ = exported
    lines = list(observation_lines(other, seconds=0.2))
    err = io.StringIO()
    out = io.StringIO()
    code = stream(Facilitator.load(path), lines[:2] + [bad] + lines[2:], out, err=err)
    assert code == 1 and err.getvalue().startswith(message), err.getvalue()
    cmds = [json.loads(x) for x in out.getvalue().splitlines()]
    assert cmds[1]["held"] is True and {k: v for k, v in cmds[1].items() if k != "held"} == \
        cmds[0]
    assert len(cmds) == len(lines)  # the stream went on


def test_a_stream_of_nothing_usable_gives_up(exported):
    path, *_ = exported
    code = stream(Facilitator.load(path), ["nope"] * 10, io.StringIO(), err=io.StringIO(),
                  max_bad_lines=5)
    assert code == 3


def test_a_vanished_person_and_more_than_five_are_handled(exported):
    path, *_ = exported
    fac = Facilitator.load(path)
    fac.reset({f"p{i}": {"azimuth": 0.5 * i} for i in range(1, 6)})
    c = fac.step({"stamp": 0.0, "persons": [{"id": "p2", "is_speaking": True}]})
    assert set(c) == {"stamp", "yaw", "pitch", "target_id", "state"}
    with pytest.raises(FacilitatorError, match="person 'p9': no free slot"):
        fac.step({"stamp": 0.1, "persons": [{"id": "p9", "is_speaking": False,
                                             "face": {"azimuth": 2.0}}]})
    with pytest.raises(FacilitatorError, match="at most 5"):
        fac.reset({f"p{i}": {"azimuth": 0.1 * i} for i in range(6)})


def test_inputs_at_another_rate_are_resampled(exported):
    """Observations at 10 Hz drive a 30-Hz policy: each runs the three ticks due."""
    path, other, *_ = exported
    fac = Facilitator.load(path)
    lines = [json.loads(x) for x in observation_lines(other, seconds=2.0)]
    fac.reset(lines[0]["seats"], lines[0]["robot"])
    for obs in lines[1::3]:
        fac.step(obs)
    assert fac._ticks == 58 and fac._last_stamp == pytest.approx(57 / 30)


def test_a_bad_export_is_named(tmp_path):
    with pytest.raises(FacilitatorError, match="not a facilitator export"):
        Facilitator.load(str(tmp_path))
    (tmp_path / "facilitator.json").write_text('{"format": 99}')
    with pytest.raises(FacilitatorError, match="export format 99"):
        Facilitator.load(str(tmp_path))


def test_a_hazard_export_needs_its_when_model(hazard_export, exported, tmp_path):
    """Export refuses a `"hazard"` facilitator without a *when* model and a *when* model
    beside another target; load names a missing `when.msgpack`."""
    import shutil

    path, cfg = hazard_export
    meta = json.loads(open(os.path.join(path, "facilitator.json")).read())
    assert meta["format"] == 3 and meta["when"]["act_dim"] == 1 and meta["members"] == 1
    fac = Facilitator.load(path)
    with pytest.raises(FacilitatorError, match="needs a \\*when\\* model"):
        export(str(tmp_path / "a"), meta["agent_config"], fac.agent_state, cfg)
    _, _, _, state, fa_cfg, _ = exported
    with pytest.raises(FacilitatorError, match="takes no \\*when\\* model"):
        export(str(tmp_path / "b"), meta["agent_config"], state, fa_cfg,
               when=(meta["when"]["agent_config"], fac.selector_state["when"]))
    broken = tmp_path / "broken"
    shutil.copytree(path, broken)
    os.remove(broken / "when.msgpack")
    with pytest.raises(FacilitatorError, match="when.msgpack"):
        Facilitator.load(str(broken))


def test_a_table_and_an_rttm_replay_as_observation_lines(tmp_path):
    """`stream_replay`: a table without speech plus an RTTM — the lines say who speaks when,
    the reset places the seats and the head where the facilitator looked."""
    import dataclasses

    from data_prep.gaze.stream_replay import replay_table
    from data_prep.gaze.table import write_table

    table, _ = simulate_session(SimConfig(num_people=4, num_frames=60), seed=1, name="g1")
    path = tmp_path / "g1.csv"
    write_table(dataclasses.replace(table, speaking=None), str(path))
    rttm = tmp_path / "g1.rttm"
    rttm.write_text("SPEAKER g1 1 0.50 0.50 <NA> <NA> anna <NA> <NA>\n")
    t = replay_table(str(path), rttm=str(rttm), speakers='{"anna": 2}')
    lines = [json.loads(x) for x in observation_lines(t)]
    assert lines[0]["type"] == "reset" and set(lines[0]["seats"]) == {"p1", "p2", "p3"}
    first = int(np.flatnonzero(t.valid[:, 0])[0])
    assert (lines[0]["head"]["yaw"], lines[0]["head"]["pitch"]) == (t.yaw[first, 0],
                                                                    t.pitch[first, 0])
    speaking = [next(p["is_speaking"] for p in x["persons"] if p["id"] == "p2")
                for x in lines[1:]]
    assert [i for i, s in enumerate(speaking) if s] == list(range(15, 30))
    with pytest.raises(Exception, match="give one of --table or --video"):
        replay_table()


class _Sink:
    """An output stream that keeps nothing but a count of the lines written to it."""

    def __init__(self):
        self.lines = 0

    def write(self, text):
        self.lines += text.count("\n")

    def flush(self):
        pass


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="needs /proc (Linux)")
def test_a_whole_session_stream_runs_in_bounded_memory(exported):
    """32,000 observation lines (a 20-s session replayed 53 times end to end, stamps running
    on) through `stream_commands`: the resident memory after the last line is within 8 MB of
    what it was after the first 4,000 (a runtime that kept its inputs, commands or a history
    per step would grow by tens of MB over the 28,000 steps between)."""
    import itertools

    path, other, *_ = exported
    lines = list(observation_lines(other))
    reset, frames = lines[0], [json.loads(line) for line in lines[1:]]
    period = len(frames) / other.fps

    def session(n):
        yield reset
        for i in range(n):
            obs = frames[i % len(frames)]
            yield json.dumps({**obs, "stamp": obs["stamp"] + (i // len(frames)) * period})

    fac = Facilitator.load(path)
    sizes = {}

    def measured(source):
        for i, line in enumerate(source, 1):
            if i in (4_001, 32_001):
                sizes[i] = _rss_bytes()
            yield line

    out = _Sink()
    code = stream(fac, itertools.chain(measured(session(32_000)), [reset]), out,
                  err=io.StringIO())
    assert code == 0 and out.lines == 32_000
    assert sizes[32_001] - sizes[4_001] < 8 * 2 ** 20, sizes


def test_an_ensemble_export_loads_back_as_the_mean_energy_of_its_members(hazard_export,
                                                                         tmp_path):
    """Two *where* members stacked and exported with `members=2` load back as an
    `IBCEnsemble` whose energy is the mean of the two members' (each member restored from
    the same file); a state that does not stack `members` is refused."""
    from ibc_jax.agents.ensemble import IBCEnsemble, num_members, stack_states

    path, cfg = hazard_export
    fac = Facilitator.load(path)
    meta = json.loads(open(os.path.join(path, "facilitator.json")).read())
    one = fac.selector_state["where"]
    other = one.replace(params=jax.tree_util.tree_map(lambda x: x * 1.1 + 0.01, one.params))
    when = (meta["when"]["agent_config"], fac.selector_state["when"])
    ens_path = export(str(tmp_path / "ens"), meta["agent_config"], stack_states([one, other]),
                      cfg, when=when, members=2)
    loaded = Facilitator.load(ens_path)
    assert isinstance(loaded.agent, IBCEnsemble)
    assert num_members(loaded.selector_state["where"]) == 2
    obs = jnp.asarray(np.random.default_rng(0).normal(size=live.LIVE_LAYOUT.dim), jnp.float32)
    actions = jnp.asarray(np.random.default_rng(1).uniform(-1, 1, (20, 2)), jnp.float32)
    got = loaded.agent.energy_fn(loaded.selector_state["where"].variables())(obs, actions)
    each = [fac.agent.energy_fn(s.variables())(obs, actions) for s in (one, other)]
    np.testing.assert_allclose(got, (each[0] + each[1]) / 2, rtol=1e-5, atol=1e-5)
    assert np.abs(np.asarray(each[0]) - np.asarray(each[1])).max() > 1e-3
    loaded.reset(seats={"a": {"azimuth": 0.5}, "b": {"azimuth": -0.5}}, robot={"azimuth": 0.0})
    cmd = loaded.step({"stamp": 0.0, "persons": [{"id": "a", "is_speaking": True}]})
    assert np.isfinite(cmd["yaw"]) and np.isfinite(cmd["pitch"])
    with pytest.raises(FacilitatorError, match="members 2, but the state stacks 3"):
        export(str(tmp_path / "bad"), meta["agent_config"], stack_states([one] * 3), cfg,
               when=when, members=2)
