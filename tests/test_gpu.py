"""The GPU where present (issue 22): the code that branches on CUDA — the torch device of the learned
features (refpose.features.base.torch_device) and mvs.backend auto (refpose.mvs.pipeline.backend) — has
its CPU branch tested everywhere and its CUDA branch tested only where CUDA exists. No test needs a GPU."""

import numpy as np
import pytest

from refpose.features.base import torch_device


def _has_cuda():
    import torch

    return torch.cuda.is_available()


def _has_pycolmap_cuda():
    import pycolmap

    return bool(pycolmap.has_cuda)


def test_device_choice(monkeypatch):
    monkeypatch.delenv("REFPOSE_DEVICE", raising=False)
    assert torch_device(cuda=False) == "cpu"
    assert torch_device(cuda=True) == "cuda"
    monkeypatch.setenv("REFPOSE_DEVICE", "cpu")  # a GPU machine can still run on the CPU
    assert torch_device(cuda=True) == "cpu"


@pytest.mark.parametrize("name", ["xfeat", "aliked+lightglue"])
def test_features_run_on_the_cpu_without_cuda(monkeypatch, name):
    import torch
    from skimage import data as skdata

    from refpose import features

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)  # the CPU branch, also on a GPU machine
    ex, ma = features.make(name)
    assert ex.device == "cpu" and next(ex.net.parameters()).device.type == "cpu"
    img = skdata.astronaut()[:384, :512]
    f0, f1 = ex(img), ex(np.ascontiguousarray(img[:, 8:]))
    assert isinstance(f0.keypoints, np.ndarray) and len(f0) > 100
    m = ma(f0, f1)
    assert isinstance(m, np.ndarray) and len(m) > 50
    # the shifted copy: matched keypoints 8 px apart
    assert np.median(np.abs(f0.keypoints[m[:, 0], 0] - f1.keypoints[m[:, 1], 0] - 8)) < 1.0


def test_xfeat_on_the_cpu_in_channels_last_order_finds_the_same_keypoints(monkeypatch):
    """On the CPU XFeat runs with its weights in channels-last order (faster convolutions): the same
    keypoints as in the default order, in the order of their scores, which float rounding may swap."""
    import torch
    from skimage import data as skdata

    from refpose import features

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    ex, _ = features.make("xfeat")
    conv = next(m for m in ex.net.modules() if isinstance(m, torch.nn.Conv2d) and m.in_channels > 1 and m.kernel_size[0] > 1)
    assert conv.weight.is_contiguous(memory_format=torch.channels_last)
    img = skdata.astronaut()[:384, :512]
    fast = ex(img)
    ex.net.to(memory_format=torch.contiguous_format)
    assert not conv.weight.is_contiguous(memory_format=torch.channels_last)
    plain = ex(img)
    a, b = np.lexsort(fast.keypoints.T), np.lexsort(plain.keypoints.T)
    assert len(fast) == len(plain) > 100
    assert np.array_equal(fast.keypoints[a], plain.keypoints[b])
    assert np.allclose(fast.descriptors[a], plain.descriptors[b], atol=1e-4)


@pytest.mark.skipif(
    not _has_cuda(), reason="no CUDA GPU (torch.cuda.is_available() is False): the GPU branch runs only where CUDA exists"
)
@pytest.mark.parametrize("name", ["xfeat", "aliked+lightglue"])
def test_features_on_cuda_agree_with_the_cpu(monkeypatch, name):
    from skimage import data as skdata

    from refpose import features

    img = skdata.astronaut()[:384, :512]
    monkeypatch.delenv("REFPOSE_DEVICE", raising=False)
    gpu, gpu_m = features.make(name)
    assert gpu.device == "cuda" and next(gpu.net.parameters()).device.type == "cuda"
    monkeypatch.setenv("REFPOSE_DEVICE", "cpu")
    cpu, _ = features.make(name)
    fg, fc = gpu(img), cpu(img)
    assert isinstance(fg.keypoints, np.ndarray)
    # most CPU keypoints have a GPU keypoint within a pixel (floating-point order differs)
    d = np.linalg.norm(fc.keypoints[:, None] - fg.keypoints[None], axis=2).min(1)
    assert np.mean(d < 1.0) > 0.9
    m = gpu_m(fg, gpu(np.ascontiguousarray(img[:, 8:])))
    assert isinstance(m, np.ndarray) and len(m) > 50


def test_mvs_backend_auto_is_the_cpu_plane_sweep_without_cuda(monkeypatch):
    import pycolmap

    from refpose.errors import InputError
    from refpose.mvs import pipeline

    monkeypatch.setattr(pycolmap, "has_cuda", False)
    assert pipeline.backend("auto") == "cpu" and pipeline.backend("cpu") == "cpu"
    with pytest.raises(InputError, match="no CUDA"):
        pipeline.backend("colmap")


@pytest.mark.skipif(
    not _has_pycolmap_cuda(), reason="pycolmap without CUDA (the pip wheel): COLMAP's PatchMatch runs only where it has CUDA"
)
def test_mvs_backend_auto_is_colmap_patchmatch_with_cuda():
    import pycolmap

    from refpose.mvs import pipeline

    assert pipeline.backend("auto") == "colmap" and pipeline.backend("colmap") == "colmap"
    assert hasattr(pycolmap, "patch_match_stereo") and hasattr(pycolmap, "PatchMatchOptions")
