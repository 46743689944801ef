"""The L2CS forward an accelerator runs (plain 3x3 convolutions, the whole batch through every
layer) against the one CPUs run (Winograd, faces one at a time through stages 1-3): the same
angles, checked here on the CPU."""
import numpy as np

from data_prep.video import convert, l2cs
from tests.data_prep.torch_fixtures import random_l2cs_state_dict


def test_accelerator_forms_give_the_cpu_angles():
    arch = l2cs.L2CSArch(blocks=(2, 2, 2, 2), widths=(4, 8, 8, 16), stem_width=8, image_size=64)
    sd = random_l2cs_state_dict(np.random.default_rng(3), arch.blocks, arch.widths,
                                arch.stem_width, arch.expansion, arch.num_bins)
    variables = convert.state_dict_to_variables(sd, arch)
    est = l2cs.GazeEstimator(arch, variables, batch_size=4)
    assert est.cpu_forms  # this machine's devices are CPUs
    plain = l2cs.fold_batchnorm(variables, arch, winograd_stages=())
    assert not any("u2" in blk for blk in plain.values())
    assert any("u2" in blk for blk in l2cs.fold_batchnorm(variables, arch).values())
    faces = [np.random.default_rng(i).integers(0, 255, (100, 90, 3), dtype=np.uint8)
             for i in range(6)]
    cpu_yaw, cpu_pitch = est(faces)
    batched = l2cs.make_predict(arch, l2cs.GAZE360, est.mesh, per_face=False)
    x = l2cs.preprocess(faces[:4], arch.image_size)
    yaw, pitch = (np.asarray(a) for a in batched(plain, x))
    np.testing.assert_allclose(yaw, cpu_yaw[:4], rtol=0, atol=1e-5)
    np.testing.assert_allclose(pitch, cpu_pitch[:4], rtol=0, atol=1e-5)
    assert np.abs(cpu_yaw).max() > 1e-3  # not a trivial zero
