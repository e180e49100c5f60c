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


@pytest.mark.parametrize("switches", [{}, {"no_shape_completion": True}, {"head_members": 2}])
def test_concurrent_branches_give_the_sequential_estimates_bit_for_bit(switches):
    config = ModelConfig(color_grid=2, surface_grid=1, **switches)
    model = _trained_like(config)
    concurrent, sequential = ViHOPE(model, config, PC), ViHOPE(model, config, PC, concurrent=False)
    frames = _frames(4)
    _assert_same([concurrent.estimate(f) for f in frames], [sequential.estimate(f) for f in frames])
    assert concurrent._executor is not None and sequential._executor is None
    concurrent.decode_voxels = sequential.decode_voxels = False          # pose only: no D_AE branch
    _assert_same([concurrent.estimate(frames[0])], [sequential.estimate(frames[0])])
    eager = ViHOPE(model, config, PC, trace=False)                        # eager modules on the worker too
    eager_sequential = ViHOPE(model, config, PC, trace=False, concurrent=False)
    _assert_same([eager.estimate(f) for f in frames[:2]], [eager_sequential.estimate(f) for f in frames[:2]])


def test_the_worker_is_made_per_process_and_off_where_it_cannot_help():
    import os

    config = ModelConfig()
    est = ViHOPE(build_model(config).eval(), config, PC)
    first = est._worker()
    assert first is not None and est._worker() is first
    est._executor = (os.getpid() + 1, first)        # as a forked child sees its parent's executor
    assert est._worker() is not first and est._executor[0] == os.getpid()
    est.concurrent = False
    assert est._worker() is None
    vita = ViHOPE(build_model(ModelConfig(kind="vita")).eval(), ModelConfig(kind="vita"), PC)
    assert vita._worker() is None and vita.estimate(_frames(1)[0]).valid


def test_run_on_keeps_the_callers_modes_and_raises_the_calls_error():
    from concurrent.futures import ThreadPoolExecutor

    from vihope.models.concurrency import run_on

    x = torch.ones(3, requires_grad=True)
    with ThreadPoolExecutor(1) as pool:
        with torch.inference_mode():
            assert torch.is_inference(run_on(pool, torch.mul, torch.ones(3), 2.0).result())
        y = run_on(pool, torch.mul, x, 2.0).result()
        assert y.requires_grad                        # grad mode on: the worker records the graph
        y.sum().backward()
        assert torch.equal(x.grad, torch.full((3,), 2.0))
        with torch.no_grad():
            assert not run_on(pool, torch.mul, x, 2.0).result().requires_grad
        with pytest.raises(ValueError, match="boom"):
            run_on(pool, _raise, "boom").result()
    calls = []
    deferred = run_on(None, calls.append, 1)
    assert calls == [] and deferred.result() is None and calls == [1]   # no executor: run at result()


def _raise(message: str):
    raise ValueError(message)
