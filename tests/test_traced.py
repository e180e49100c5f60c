"""Frozen TorchScript graphs at inference (vihope.models.traced): same estimates bit for bit, shape errors, fallback."""

import numpy as np
import pytest
import torch

from vihope.data.synthetic import render_frame, synthetic_objects
from vihope.estimator import ViHOPE, example_frame
from vihope.models import ModelConfig, build_model
from vihope.models.traced import TRACED_MODULES, TracedModule, trace_for_inference
from vihope.preprocess import PreprocessConfig

PC = PreprocessConfig(crop_size=32, max_depth_points=256, max_tactile_points=64)
K = np.array([[115.2, 0.0, 31.5], [0.0, 115.2, 31.5], [0.0, 0.0, 1.0]])


def _frames(n: int) -> list:
    obj = synthetic_objects()[0]
    rng = np.random.default_rng(1)
    out = []
    for i in range(n):
        q = np.array([0.9, 0.1 * i, 0.3, 0.2])
        out.append(render_frame(obj, np.r_[0.01 * i, 0.0, 0.4, q / np.linalg.norm(q)], K, 64, rng, 0.2)[0])
    return out


def _trained_like(config: ModelConfig) -> torch.nn.Module:
    """A model whose BatchNorm statistics are not the defaults (a few training-mode passes), in eval mode."""
    model = build_model(config, seed=3).train()
    est = ViHOPE(model, config, PC, trace=False)
    with torch.no_grad():
        for _ in range(2):
            model(est._batch(_frames(3)))
    return model.eval()


def _assert_same(a, b) -> None:
    for x, y in zip(a, b):
        assert x.valid == y.valid
        for field in ("position", "quaternion", "voxels", "latent", "centroid"):
            np.testing.assert_array_equal(getattr(x, field), getattr(y, field), err_msg=field)


@pytest.mark.parametrize("switches", [{}, {"no_vis_gan": True}, {"no_shape_completion": True}, {"no_vis_mlp": True},
                                      {"head_members": 2, "image_pose_head": True}])
def test_traced_estimates_equal_eager_bit_for_bit(switches):
    config = ModelConfig(color_grid=2, surface_grid=1, **switches)
    model = _trained_like(config)
    traced, eager = ViHOPE(model, config, PC), ViHOPE(model, config, PC, trace=False)
    assert traced.traced == {name: "traced" for name in TRACED_MODULES} and eager.traced == {}
    assert all(isinstance(getattr(traced._net, n), TracedModule) for n in TRACED_MODULES)
    assert not any(isinstance(getattr(eager._net, n), TracedModule) for n in TRACED_MODULES)
    frames = _frames(5)
    _assert_same(traced.estimate_batch(frames), eager.estimate_batch(frames))      # batch 5, traced at batch 1
    _assert_same([traced.estimate(f) for f in frames], [eager.estimate(f) for f in frames])


def test_traced_module_checks_its_inputs():
    est = ViHOPE(build_model(ModelConfig(no_vis_gan=True)).eval(), ModelConfig(no_vis_gan=True), PC)
    with pytest.raises(ValueError, match=r"traced encoder expects \(B, 32, 32, 32\) inputs, got \(1, 16, 16, 16\)"):
        est._net.encoder(torch.zeros(1, 16, 16, 16))
    with pytest.raises(ValueError, match="traced image_encoder expects"):
        est._net.image_encoder(torch.zeros(2, 3, 48, 48))
    with pytest.raises(ValueError, match=r"traced generator takes 2 arguments \(None at \[1\]\)"):
        est._net.generator(torch.zeros(1, 128), torch.zeros(1, 128))   # No-Vis-GAN: no image condition


class _Untraceable(torch.nn.Module):
    """Returns a Python list, which a trace cannot record."""

    def forward(self, latent):
        return [1, 2]


def test_untraceable_module_stays_eager_with_a_warning():
    model = build_model(ModelConfig()).eval()
    est = ViHOPE(model, ModelConfig(), PC, trace=False)
    net = est._net
    net.decoder = _Untraceable()
    with pytest.warns(RuntimeWarning, match="decoder could not be traced and runs eagerly"):
        status = trace_for_inference(net, est._batch([example_frame()]))
    assert status["decoder"].startswith("eager (") and isinstance(net.decoder, _Untraceable)
    assert status["encoder"] == "traced" and isinstance(net.encoder, TracedModule)
    with pytest.raises(ValueError, match="expects a ViHOPENet"):
        trace_for_inference(torch.nn.Linear(2, 2), {})


def test_baselines_are_not_traced():
    est = ViHOPE(build_model(ModelConfig(kind="vita")).eval(), ModelConfig(kind="vita"), PC)
    assert est.traced == {}
    assert est.estimate(_frames(1)[0]).valid
