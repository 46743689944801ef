"""L2CS decoding, Flax model vs NumPy reference, torch-zip reader and converter errors."""
import io
import os
import pickle
import subprocess
import sys
import textwrap
import tracemalloc
import zipfile

import jax
import numpy as np
import pytest

from data_prep.video import convert, l2cs
from data_prep.video import torch_checkpoint as tc
from tests.data_prep.torch_fixtures import (
    numpy_l2cs_forward,
    op_build,
    random_l2cs_state_dict,
    raw_state_dict_pickle,
    raw_storage,
    raw_tensor,
    write_raw_torch_zip,
    write_torch_zip,
)

TINY = l2cs.L2CSArch.tiny()


def _tiny_sd(seed=0, **kw):
    a = TINY
    return random_l2cs_state_dict(np.random.default_rng(seed), a.blocks, a.widths, a.stem_width,
                                  a.expansion, a.num_bins, **kw)


# ---------------------------------------------------------------- decoding
def test_decode_one_hot_gaze360():
    for i in (0, 1, 45, 89):
        z = np.full(90, -1e4, np.float32)
        z[i] = 0.0
        assert float(np.rad2deg(l2cs.decode_bins(z))) == pytest.approx(4 * i - 180, abs=1e-3)


def test_decode_uniform_and_mpii():
    # Uniform: E[i] = 44.5 -> 4*44.5 - 180 = -2 degrees.
    assert float(np.rad2deg(l2cs.decode_bins(np.zeros(90)))) == pytest.approx(-2.0, abs=1e-4)
    # MPIIGaze: 28 bins x 3°, offset 42: uniform -> 3*13.5 - 42 = -1.5; one-hot bin 20 -> 18.
    mpii = float(np.rad2deg(l2cs.decode_bins(np.zeros(28), l2cs.MPIIGAZE)))
    assert mpii == pytest.approx(-1.5, abs=1e-4)
    z = np.full((2, 28), -1e4)
    z[0, 20] = 0
    z[1, 3] = z[1, 5] = 0  # two equal bins -> mean index 4 -> 3*4-42 = -30
    np.testing.assert_allclose(np.rad2deg(l2cs.decode_bins(z, l2cs.MPIIGAZE)), [18.0, -30.0],
                               atol=1e-3)
    with pytest.raises(ValueError, match="90 bins"):
        l2cs.decode_bins(np.zeros(28))


def test_decode_matches_hand_softmax():
    z = np.random.default_rng(3).standard_normal(90)
    p = np.exp(z - z.max())
    p /= p.sum()
    expected = np.deg2rad(4 * (p * np.arange(90)).sum() - 180)
    assert float(l2cs.decode_bins(z)) == pytest.approx(expected, rel=1e-5)


def test_preprocess_values():
    face = np.zeros((50, 40, 3), np.uint8)
    face[..., 0] = 255  # blue channel in BGR
    x = l2cs.preprocess([face], 448)
    assert x.shape == (1, 448, 448, 3)
    expected = [(0 - .485) / .229, (0 - .456) / .224, (1 - .406) / .225]  # RGB order
    np.testing.assert_allclose(x[0, 10, 10], expected, rtol=1e-5)


# ---------------------------------------------------------------- model vs NumPy reference
def test_flax_matches_numpy_reference_via_torch_zip(tmp_path):
    sd = _tiny_sd()
    path = tmp_path / "tiny.pkl"
    # Exercise non-contiguous storage layouts too.
    write_torch_zip(path, sd, layouts={"fc_yaw_gaze.weight": "fortran",
                                       "layer2.0.conv1.weight": ("offset", 5)})
    loaded = tc.load_state_dict(path)
    assert set(loaded) == set(sd)
    for k in sd:
        np.testing.assert_array_equal(loaded[k], sd[k])
    variables = convert.load_l2cs_weights(path, TINY)
    x = np.random.default_rng(1).standard_normal((2, 64, 64, 3)).astype(np.float32)
    yaw_l, pitch_l = jax.jit(l2cs.L2CS(TINY).apply)(variables, x)
    ry, rp = numpy_l2cs_forward(sd, x, TINY.blocks)
    np.testing.assert_allclose(np.asarray(yaw_l), ry, rtol=2e-4, atol=2e-4)
    np.testing.assert_allclose(np.asarray(pitch_l), rp, rtol=2e-4, atol=2e-4)
    # Batched jitted estimator (pads to batch 2) decodes the fc_yaw_gaze head as yaw.
    faces = [np.random.default_rng(i).integers(0, 255, (30, 30, 3), dtype=np.uint8)
             for i in range(3)]
    est = l2cs.GazeEstimator(TINY, variables, batch_size=2)
    ey, ep = est(faces)
    xf = l2cs.preprocess(faces, 64)
    ry2, rp2 = numpy_l2cs_forward(sd, xf, TINY.blocks)
    def dec(z):
        e = np.exp(z - z.max(1, keepdims=True))
        return np.deg2rad(4 * (e / e.sum(1, keepdims=True)) @ np.arange(90) - 180)

    np.testing.assert_allclose(ey, dec(ry2), atol=1e-4)
    np.testing.assert_allclose(ep, dec(rp2), atol=1e-4)


DATA_PARALLEL_SCRIPT = textwrap.dedent("""
    import jax, numpy as np
    from data_prep.video import l2cs
    assert jax.device_count() == 2, jax.devices()
    arch = l2cs.L2CSArch.tiny()
    variables = l2cs.init_variables(arch, jax.random.PRNGKey(3))
    faces = [np.random.default_rng(i).integers(0, 255, (30, 30, 3), dtype=np.uint8)
             for i in range(5)]
    two = l2cs.GazeEstimator(arch, variables, batch_size=3)
    one = l2cs.GazeEstimator(arch, variables, batch_size=3,
                             mesh=l2cs.faces_mesh(jax.devices()[:1]))
    assert (two.mesh.size, two.batch_size, one.mesh.size, one.batch_size) == (2, 4, 1, 3)
    (y2, p2), (y1, p1) = two(faces), one(faces)
    assert y2.shape == (5,) and np.isfinite(y2).all() and np.ptp(y2) > 0
    np.testing.assert_allclose(y2, y1, rtol=0, atol=1e-5)
    np.testing.assert_allclose(p2, p1, rtol=0, atol=1e-5)
    # Each device computes half of the batch.
    yaw, _ = two._predict(two.folded, l2cs.preprocess(faces[:4], arch.image_size))
    assert sorted(s.data.shape for s in yaw.addressable_shards) == [(2,), (2,)]
    assert len({s.device for s in yaw.addressable_shards}) == 2
    print("DATA_PARALLEL_OK")
""")


def test_estimator_splits_faces_over_devices_with_the_same_angles():
    """With two CPU devices the estimator rounds its batch up to a multiple of 2, gives each
    device half of it, and returns the angles a one-device estimator returns."""
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
           "JAX_PLATFORMS": "cpu"}
    result = subprocess.run([sys.executable, "-c", DATA_PARALLEL_SCRIPT], env=env,
                            capture_output=True, text=True, timeout=300)
    assert "DATA_PARALLEL_OK" in result.stdout, result.stdout + result.stderr


def test_folded_forward_matches_plain_model_and_numpy():
    """The estimator's fast path (BatchNorm folded into the convs at load time, ReLU after a
    bias, pool as a dot) equals the plain Flax model and the NumPy reference (random BN
    statistics, so the fold is not the identity)."""
    sd = _tiny_sd(seed=4)
    variables = convert.state_dict_to_variables(sd, TINY)
    folded = l2cs.fold_batchnorm(variables, TINY)
    # The fold moved the BN statistics into the weights: kernels differ from the raw ones.
    assert not np.allclose(folded["layer1_0"]["w2"], variables["params"]["layer1_0"]["conv2"]
                           ["kernel"])
    x = np.random.default_rng(5).standard_normal((3, 64, 64, 3)).astype(np.float32)
    _check_folded_forward(sd, variables, folded, TINY, x)


def _check_folded_forward(sd, variables, folded, arch, x):
    """folded_forward == the plain Flax model (1e-4) == the NumPy reference (2e-4)."""
    fy, fp = jax.jit(lambda f, x: l2cs.folded_forward(f, x, arch))(folded, x)
    py, pp = jax.jit(l2cs.L2CS(arch).apply)(variables, x)
    np.testing.assert_allclose(np.asarray(fy), np.asarray(py), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(fp), np.asarray(pp), rtol=1e-4, atol=1e-5)
    ry, rp = numpy_l2cs_forward(sd, x, arch.blocks)
    np.testing.assert_allclose(np.asarray(fy), ry, rtol=2e-4, atol=2e-4)
    np.testing.assert_allclose(np.asarray(fp), rp, rtol=2e-4, atol=2e-4)


@pytest.mark.parametrize("shape", [(2, 6, 8, 5), (1, 7, 5, 3), (1, 1, 1, 2)])
def test_winograd_conv_matches_direct_convolution(shape):
    """F(2x2, 3x3) on even and odd sizes (odd ones padded and cropped) equals the direct
    3x3 / stride 1 / pad 1 cross-correlation."""
    rng = np.random.default_rng(sum(shape))
    x = rng.standard_normal(shape).astype(np.float32)
    w = rng.standard_normal((3, 3, shape[-1], 7)).astype(np.float32)
    direct = jax.lax.conv_general_dilated(x, w, (1, 1), ((1, 1), (1, 1)),
                                          dimension_numbers=("NHWC", "HWIO", "NHWC"),
                                          precision=jax.lax.Precision.HIGHEST)
    wino = jax.jit(l2cs.conv3x3_winograd)(x, l2cs.winograd_kernel(w))
    assert wino.shape == direct.shape == shape[:3] + (7,)
    np.testing.assert_allclose(np.asarray(wino), np.asarray(direct), rtol=1e-5,
                               atol=1e-5 * float(np.abs(direct).max()))


def test_folded_forward_with_winograd_blocks_matches_plain_model_and_numpy():
    """With two blocks per stage the stride-1 3x3 convolutions of stages 2-4 take the
    Winograd path (stage 1 and the strided first blocks stay direct); the forward still equals
    the plain model and the NumPy reference."""
    arch = l2cs.L2CSArch(blocks=(2, 2, 2, 2), widths=(4, 8, 8, 16), stem_width=8, image_size=64)
    sd = random_l2cs_state_dict(np.random.default_rng(8), arch.blocks, arch.widths,
                                arch.stem_width, arch.expansion, arch.num_bins)
    variables = convert.state_dict_to_variables(sd, arch)
    folded = l2cs.fold_batchnorm(variables, arch)
    assert {k for k in folded if "u2" in folded[k]} == {"layer2_1", "layer3_1", "layer4_1"}
    assert folded["layer2_1"]["u2"].shape == (16, 8, 8) and "w2" not in folded["layer2_1"]
    x = np.random.default_rng(9).standard_normal((2, 64, 64, 3)).astype(np.float32)
    _check_folded_forward(sd, variables, folded, arch, x)


def test_module_prefix_and_round_trip(tmp_path):
    sd = _tiny_sd(seed=2)
    write_torch_zip(tmp_path / "m.pkl", sd, module_prefix=True)
    loaded = tc.load_state_dict(tmp_path / "m.pkl")
    assert set(loaded) == set(sd)
    v = convert.state_dict_to_variables(loaded, TINY)
    back = convert.variables_to_state_dict(v)
    for k, arr in back.items():
        np.testing.assert_array_equal(arr, sd[k])


def test_full_resnet50_key_count():
    shapes = convert.expected_shapes(l2cs.L2CSArch.full())
    # 269 tensors + 53 num_batches_tracked + fc_finetune (2) = 324 state_dict entries.
    assert len(shapes) == 269
    n = sum(int(np.prod(s)) for p, s in shapes.items() if p[0] == "params")
    # torchvision resnet50 without fc: 23,508,032 params; + 2 heads 2048*90+90.
    assert n == 23_508_032 + 2 * (2048 * 90 + 90)


# ---------------------------------------------------------------- errors
def test_non_zip_file(tmp_path):
    p = tmp_path / "weights.pkl"
    p.write_bytes(b"\x80\x02}q\x00." + b"x" * 100)
    with pytest.raises(tc.CheckpointError, match=r"weights\.pkl.*not a PyTorch zip"):
        tc.load_state_dict(p)


def test_missing_file(tmp_path):
    with pytest.raises(tc.CheckpointError, match="not found"):
        tc.load_state_dict(tmp_path / "nope.pkl")


def test_truncated_zip(tmp_path):
    p = tmp_path / "t.pkl"
    write_torch_zip(p, _tiny_sd())
    data = p.read_bytes()
    for cut in (len(data) // 2, len(data) - 30):
        q = tmp_path / f"trunc{cut}.pkl"
        q.write_bytes(data[:cut])
        with pytest.raises(tc.CheckpointError, match=f"trunc{cut}"):
            tc.load_state_dict(q)


def test_foreign_zip(tmp_path):
    p = tmp_path / "foreign.zip"
    with zipfile.ZipFile(p, "w") as zf:
        zf.writestr("readme.txt", "hello")
    with pytest.raises(tc.CheckpointError, match="foreign.zip.*data.pkl"):
        tc.load_state_dict(p)


class _Evil:
    def __init__(self, cmd):
        self.cmd = cmd

    def __reduce__(self):
        return os.system, (self.cmd,)


def test_malicious_pickle_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    buf = io.BytesIO()
    pickle.dump({"conv1.weight": _Evil(f"touch {marker}")}, buf, protocol=2)
    p = tmp_path / "evil.pkl"
    with zipfile.ZipFile(p, "w") as zf:
        zf.writestr("archive/data.pkl", buf.getvalue())
    with pytest.raises(tc.UnsafeCheckpointError, match=r"evil\.pkl.*(posix|os|nt)\.system"):
        tc.load_state_dict(p)
    assert not marker.exists()
    # Sanity: the same pickle really would run a command under the stock unpickler.
    assert b"system" in buf.getvalue()


def test_short_storage(tmp_path):
    sd = {"a": np.arange(10, dtype=np.float32)}
    p = tmp_path / "s.pkl"
    write_torch_zip(p, sd)
    with zipfile.ZipFile(p) as zf:
        entries = {n: zf.read(n) for n in zf.namelist()}
    entries["archive/data/0"] = entries["archive/data/0"][:12]
    q = tmp_path / "short.pkl"
    with zipfile.ZipFile(q, "w") as zf:
        for n, b in entries.items():
            zf.writestr(n, b)
    with pytest.raises(tc.CheckpointError, match="short.pkl.*12 bytes"):
        tc.load_state_dict(q)


# ---------------------------------------------------------------- hand-built malicious zips
F4 = np.arange(4, dtype=np.float32)


def _raw_zip(tmp_path, name, tensors, storages=None, build=b"", **kw):
    """Zip with {key: raw_tensor bytes}; storages default to '0' = F4."""
    p = tmp_path / f"{name}.pkl"
    write_raw_torch_zip(p, raw_state_dict_pickle(tensors, build=build),
                        storages if storages is not None else {"0": F4.tobytes()}, **kw)
    return p


def _load_small(p):
    """Load `p`, asserting the reader never allocates more than 4 MB while doing it."""
    tracemalloc.start()
    try:
        return tc.load_state_dict(p)
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < 4e6, f"reading {p} allocated {peak / 1e6:.0f} MB"


def test_raw_fixture_round_trip(tmp_path):
    """The hand-built zips are real checkpoints: a legit one (with torch's `_metadata` BUILD,
    a transposed view, a tied weight, two disjoint views of one storage) loads exactly."""
    st = raw_storage("0", 4)
    p = _raw_zip(tmp_path, "ok", {"w": raw_tensor(st, 0, (2, 2), (1, 2)),
                                  "tied": raw_tensor(st, 0, (2, 2), (1, 2)),
                                  "lo": raw_tensor(raw_storage("1", 6), 0, (3,), (1,)),
                                  "hi": raw_tensor(raw_storage("1", 6), 3, (3,), (1,))},
                 storages={"0": F4.tobytes(), "1": np.arange(6, dtype=np.float32).tobytes()},
                 build=op_build({"_metadata": {"": {"version": 1}}}))
    sd = _load_small(p)
    np.testing.assert_array_equal(sd["w"], F4.reshape(2, 2).T)
    np.testing.assert_array_equal(sd["tied"], sd["w"])
    np.testing.assert_array_equal(np.concatenate([sd["lo"], sd["hi"]]), np.arange(6))
    assert sd["w"].dtype == np.float32


@pytest.mark.parametrize("size, stride, offset, match", [
    ((16384, 16384), (0, 0), 0, r"stride 0 on dimension 0 of size 16384"),
    ((2 ** 40,), (0,), 0, r"stride 0 on dimension 0"),
    ((1, 16384), (4, 0), 0, r"stride 0 on dimension 1"),
    ((2 ** 40,), (1,), 0, r"exceeds its storage of 4 elements"),
    ((16384, 16384), (1, 1), 0, r"overlap"),
    ((2, 2), (2, 1), 1, r"exceeds its storage of 4 elements"),
])
def test_declared_size_is_bounded_by_the_storage(tmp_path, size, stride, offset, match):
    """A 600-byte file may not declare a GiB tensor: zero / overlapping strides and extents
    past the storage are refused, naming the file, the tensor and its storage record, before
    anything big is allocated."""
    p = _raw_zip(tmp_path, "big", {"conv1.weight": raw_tensor(raw_storage("0", 4), offset,
                                                              size, stride)})
    assert p.stat().st_size < 1000
    with pytest.raises(tc.CheckpointError,
                       match=rf"big\.pkl: tensor 'conv1\.weight' \(storage record "
                             rf"'archive/data/0'.*{match}"):
        _load_small(p)


def test_overlapping_views_of_one_storage_are_bounded(tmp_path):
    """Many distinct views of one storage may not add up to more bytes than it holds."""
    st = raw_storage("0", 4)
    p = _raw_zip(tmp_path, "views", {f"v{i}": raw_tensor(st, i, (3,), (1,)) for i in range(2)})
    with pytest.raises(tc.CheckpointError, match=r"views\.pkl: .*'v1'.*24 bytes.*"
                                                 r"'archive/data/0', which holds 16"):
        _load_small(p)


def test_compressed_storage_is_refused(tmp_path):
    """A 1 MB deflated storage that inflates to 256 MB (torch never compresses storages)."""
    n = 1 << 26
    p = _raw_zip(tmp_path, "bomb", {"w": raw_tensor(raw_storage("0", n), 0, (n,), (1,))},
                 storages={"0": bytes(4 * n)}, compress_storages=True)
    assert p.stat().st_size < 2e6
    with pytest.raises(tc.CheckpointError,
                       match=r"bomb\.pkl: storage record 'archive/data/0' is compressed"):
        _load_small(p)


def test_pickle_size_cap(tmp_path, monkeypatch):
    p = _raw_zip(tmp_path, "ok", {"w": raw_tensor(raw_storage("0", 4), 0, (4,), (1,))})
    monkeypatch.setattr(tc, "MAX_PICKLE_BYTES", 100)
    with pytest.raises(tc.CheckpointError, match=r"ok\.pkl: 'archive/data.pkl' declares \d+ "
                                                 r"bytes, over the 100-byte limit"):
        tc.load_state_dict(p)


@pytest.mark.parametrize("where, target", [
    ("type", "torch.FloatStorage"),         # would make the storage '<U1' / 'V4' / '<M8[s]'
    ("storage", "storage record 'archive/data/0'"),
    ("tensor", "a tensor on storage record"),
    ("dict", "an OrderedDict"),
])
@pytest.mark.parametrize("state", [{"dtype": "<U1"}, {"dtype": "<M8[s]"},
                                   (None, {"dtype": "V4"})], ids=["U1", "M8", "slots-V4"])
def test_build_cannot_swap_dtype(tmp_path, where, target, state):
    """pickle BUILD (`__setstate__`) is refused on storage types, storages, tensors and on the
    state_dict itself (beyond torch's `_metadata`): no dtype swap, no shadowed methods."""
    b = op_build(state)
    st = raw_storage("0", 4, type_build=b if where == "type" else b"",
                     build=b if where == "storage" else b"")
    p = _raw_zip(tmp_path, "swap", {"w": raw_tensor(st, 0, (4,), (1,),
                                                    build=b if where == "tensor" else b"")},
                 build=b if where == "dict" else b"")
    with pytest.raises(tc.UnsafeCheckpointError,
                       match=rf"swap\.pkl: checkpoint pickle tries to modify {target}"):
        tc.load_state_dict(p)


def test_loaded_dtypes_are_numeric(tmp_path):
    """Every storage type the reader knows gives a plain numeric array (or is refused)."""
    for name in tc._STORAGE_DTYPES:
        p = _raw_zip(tmp_path, name, {"w": raw_tensor(raw_storage("0", 2, stype=name), 0, (2,),
                                                      (1,))}, storages={"0": bytes(16)})
        if name == "BFloat16Storage":
            with pytest.raises(tc.CheckpointError, match=r"BFloat16Storage.*not supported"):
                tc.load_state_dict(p)
            continue
        a = tc.load_state_dict(p)["w"]
        assert a.dtype.kind in "biuf" and a.dtype.isnative and a.shape == (2,), name


def test_missing_and_unexpected_keys():
    sd = _tiny_sd()
    del sd["layer3.0.conv2.weight"]
    sd["layer9.0.conv1.weight"] = np.zeros((1, 1, 1, 1), np.float32)
    with pytest.raises(convert.ConversionError) as e:
        convert.state_dict_to_variables(sd, TINY, source="ckpt.pkl")
    msg = str(e.value)
    assert "ckpt.pkl" in msg and "missing keys [layer3.0.conv2.weight]" in msg
    assert "unexpected keys [layer9.0.conv1.weight]" in msg


def test_shape_mismatch():
    sd = _tiny_sd()
    sd["fc_yaw_gaze.bias"] = np.zeros(28, np.float32)
    with pytest.raises(convert.ConversionError, match=r"fc_yaw_gaze.bias: got \(28,\)"):
        convert.state_dict_to_variables(sd, TINY)


def test_torchvision_resnet50_matches():
    torch = pytest.importorskip("torch")
    tv = pytest.importorskip("torchvision")
    torch.manual_seed(0)
    net = tv.models.resnet50()
    net.eval()
    sd = {k: v.detach().numpy() for k, v in net.state_dict().items() if not k.startswith("fc.")}
    rng = np.random.default_rng(0)
    for h in ("fc_yaw_gaze", "fc_pitch_gaze"):
        sd[f"{h}.weight"] = (rng.standard_normal((90, 2048)) * 0.01).astype(np.float32)
        sd[f"{h}.bias"] = np.zeros(90, np.float32)
    arch = l2cs.L2CSArch(image_size=224)
    variables = convert.state_dict_to_variables(sd, arch)
    x = rng.standard_normal((1, 224, 224, 3)).astype(np.float32)
    with torch.no_grad():
        trunk = torch.nn.Sequential(*list(net.children())[:-1])
        feat = trunk(torch.from_numpy(x.transpose(0, 3, 1, 2))).flatten(1).numpy()
    ref = feat @ sd["fc_yaw_gaze.weight"].T
    yaw_l, _ = jax.jit(l2cs.L2CS(arch).apply)(variables, x)
    np.testing.assert_allclose(np.asarray(yaw_l), ref, rtol=1e-3, atol=1e-3)


def test_full_size_state_dict_converts():
    """A torchvision-layout ResNet-50 L2CS state_dict (324 entries) maps onto the Flax model."""
    a = l2cs.L2CSArch.full()
    sd = random_l2cs_state_dict(np.random.default_rng(0), a.blocks, a.widths, a.stem_width,
                                a.expansion, a.num_bins)
    assert len(sd) == 324
    n_params = sum(v.size for k, v in sd.items()
                   if not k.endswith(("running_mean", "running_var", "num_batches_tracked")))
    assert round(n_params / 1e6, 1) == 23.9
    v = convert.state_dict_to_variables({"module." + k: x for k, x in sd.items()}, a)
    np.testing.assert_array_equal(np.asarray(v["params"]["layer4_0"]["downsample_conv"]["kernel"]),
                                  sd["layer4.0.downsample.0.weight"].transpose(2, 3, 1, 0))
    np.testing.assert_array_equal(np.asarray(v["batch_stats"]["layer3_5"]["bn2"]["var"]),
                                  sd["layer3.5.bn2.running_var"])
    np.testing.assert_array_equal(np.asarray(v["params"]["fc_pitch_gaze"]["kernel"]),
                                  sd["fc_pitch_gaze.weight"].T)
