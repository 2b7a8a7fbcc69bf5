"""The model's rendering does not depend on the unit of the poses."""

import copy

import torch

from evhdr.fields import TensorVMField
from evhdr.model import EvHDRModel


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
