"""The model: its rendering does not depend on the unit of the poses, its volume reads the same
however the CPU splits it, a chunked render is the whole render, and a field drifted beyond
any exposure still renders finite."""

import copy

import numpy as np
import torch

from evhdr.fields import TensorVMField
from evhdr.model import LOG_RADIANCE_SPAN, EvHDRModel, bounded


def _model(k: float) -> EvHDRModel:
    torch.manual_seed(0)
    field = TensorVMField(res=16)
    with torch.no_grad():  # random structure, so that the densities matter
        for p in field.sigma_vm.parameters():
            p.add_(0.3 * torch.randn_like(p))
    aabb = torch.tensor([[-1.0, -1.0, 0.0], [1.0, 1.0, 3.0]]) * k
    return EvHDRModel(copy.deepcopy(field), aabb, near=0.2 * k, far=3.0 * k, n_samples=32)


def test_a_scene_in_other_pose_units_renders_the_same():
    """COLMAP's poses come at an arbitrary scale (22x the simulator's metres on the default
    recording): the same rays in units k times larger must give the same image and occupancy.
    With densities per world unit they did not, and the default pipeline lost about 8 dB."""
    g = torch.Generator().manual_seed(1)
    o = torch.zeros(64, 3)
    d = torch.nn.functional.normalize(
        torch.randn(64, 3, generator=g) * 0.3 + torch.tensor([0, 0, 1.0]), dim=-1
    )
    out = {}
    for k in (1.0, 22.0):
        m = _model(k)
        frac = m.update_grid(torch.Generator().manual_seed(2))
        with torch.no_grad():
            r = m.render_rays(o * k, d, torch.Generator().manual_seed(3))
        out[k] = (r, frac, m.grid.occupied.clone())
    (a, fa, ga), (b, fb, gb) = out[1.0], out[22.0]
    assert 0.05 < float(a["opacity"].mean()) < 0.95  # neither empty nor a wall: a real test
    assert torch.allclose(a["radiance"], b["radiance"], rtol=1e-4, atol=1e-6)
    assert torch.allclose(a["weights"], b["weights"], atol=1e-5)
    assert torch.allclose(a["depth"] * 22.0, b["depth"], rtol=1e-4)
    assert fa == fb and torch.equal(ga, gb)


def _reference_features(vm, x: torch.Tensor) -> torch.Tensor:
    """TensorVM's features read as one batch item: what the thread split must reproduce."""
    import torch.nn.functional as F

    from evhdr.fields import _LINES, _PLANES

    feats = []
    for (a, b), c, plane, line in zip(_PLANES, _LINES, vm.planes, vm.lines, strict=True):
        pg = x[:, (a, b)].view(1, -1, 1, 2)
        lg = torch.stack([torch.zeros_like(x[:, c]), x[:, c]], -1).view(1, -1, 1, 2)
        pf = F.grid_sample(plane, pg, align_corners=True)[0, :, :, 0]
        lf = F.grid_sample(line, lg, align_corners=True)[0, :, :, 0]
        feats.append((pf * lf).t())
    return torch.cat(feats, -1)


def test_the_volume_split_across_threads_reads_and_learns_as_one_batch():
    """On the CPU each thread reads its own share of the points (evhdr/fields.py); point
    counts that do not divide by the threads are padded. The features and the volume's
    gradients must be those of one batch item, in the points' order."""
    from evhdr.fields import TensorVM

    threads = torch.get_num_threads()
    try:
        for t in (1, 3):
            torch.set_num_threads(t)
            for n in (1, 2, 1000):
                torch.manual_seed(n)
                vm = TensorVM(n_comp=4, res=16, init_scale=0.5)
                x = torch.rand(n, 3) * 2 - 1
                w = torch.randn(n, 12)
                got = vm(x)
                want = _reference_features(vm, x)
                assert got.shape == (n, 12)
                assert torch.allclose(got, want, atol=1e-6)
                g_got = torch.autograd.grad((got * w).sum(), [*vm.planes, *vm.lines])
                g_want = torch.autograd.grad((want * w).sum(), [*vm.planes, *vm.lines])
                for a, b in zip(g_got, g_want, strict=True):
                    assert torch.allclose(a, b, atol=1e-5)
    finally:
        torch.set_num_threads(threads)


def test_an_image_rendered_in_chunks_is_the_image_rendered_at_once():
    """render_image renders a CPU-sized chunk of rays at a time (evhdr/export.py); the chunks
    must come back in the pixels' order."""
    from evhdr.export import render_image

    m = _model(1.0).eval()
    K = torch.tensor([[20.0, 0, 12], [0, 20.0, 9], [0, 0, 1]])
    c2w = torch.eye(4)
    whole = render_image(m, K, c2w, 24, 18, chunk=24 * 18)
    parts = render_image(m, K, c2w, 24, 18, chunk=50)  # 432 rays: chunks of 50 and one of 32
    assert float(whole["radiance"].std()) > 0  # an image with structure, not a flat fill
    assert np.allclose(parts["radiance"], whole["radiance"], rtol=1e-5, atol=1e-7)
    assert np.allclose(parts["depth"], whole["depth"], rtol=1e-5, atol=1e-6)


def test_a_field_drifted_beyond_float32s_exp_still_renders_finite_and_can_come_back():
    """Where the frames clip and no event fires, nothing holds the field's level: frames-only
    on the over-exposed desk recording drifted to ln R 64 above its centre by step 5000 and its
    loss turned NaN at step 8001 of 10000 when exp overflowed (session 72). ln R 200 overflows
    float32's exp unbounded; rendered, it must stay finite, and the gradient must still reach
    the field (straight through the bound) so that a loss can bring it back."""
    m = _model(1.0)
    with torch.no_grad():
        m.field.mlp[-1].bias.fill_(200.0)  # every sample's ln R about 200
    o, d = torch.zeros(16, 3), torch.tensor([[0.0, 0.0, 1.0]]).expand(16, 3)
    out = m.render_rays(o, d, torch.Generator().manual_seed(0))
    assert torch.isfinite(out["radiance"]).all() and torch.isfinite(out["log_radiance"]).all()
    assert float(out["log_radiance"].detach().max()) <= LOG_RADIANCE_SPAN + 1e-4  # the centre is 0
    out["log_radiance"].mean().backward()
    g = m.field.mlp[-1].bias.grad
    assert torch.isfinite(g).all() and float(g.sum()) > 0  # descent lowers it


def test_the_bound_is_the_identity_inside_it():
    """Every run that stays within the bound trains bit for bit as before it existed."""
    x = torch.linspace(-29.9, 29.9, 101, dtype=torch.float32).requires_grad_()
    y = bounded(x, 0.0, LOG_RADIANCE_SPAN)
    assert torch.equal(y, x)
    (gx,) = torch.autograd.grad((y * torch.arange(101.0)).sum(), x)
    assert torch.equal(gx, torch.arange(101.0))
    far = bounded(torch.tensor([-100.0, 100.0]), 5.0, 30.0)
    assert far.tolist() == [-25.0, 35.0]
