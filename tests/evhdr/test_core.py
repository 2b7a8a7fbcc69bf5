"""Unit tests of the functional core: rays, compositing, CRF, losses, metrics."""

import math
from statistics import NormalDist

import numpy as np
import pytest
import torch

from calibrate.camera import Camera, camera_rays
from capture.sim.crf import CRFS, apply_crf, crf_table
from capture.sim.events import EventGenerator
from evhdr.crf import CRF, LinearCRF, crf_log_convexity, log_convexity, monotonicity
from evhdr.losses import (
    EventReading,
    PolarityBalance,
    ThresholdScale,
    event_loss,
    expected_event_change,
    frame_loss,
    unit_exposure_loss,
)
from evhdr.metrics import (
    above_max,
    error_by_level,
    fit_scale,
    hdr_metrics,
    log_contrast,
    signed_ratio,
)
from evhdr.rays import image_rays, pixel_rays, scale_intrinsics
from evhdr.render import composite, composite_reference, distortion_loss


def _K(w=8, h=6, f=5.0):
    return torch.tensor([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])


def test_ray_through_pixel_centre_projects_to_centre():
    K = _K()
    o, d = pixel_rays(K, torch.eye(4), torch.tensor([0, 7]), torch.tensor([0, 5]))
    uv = (K @ (d / d[:, 2:]).T).T[:, :2]
    assert torch.allclose(uv, torch.tensor([[0.5, 0.5], [7.5, 5.5]]))
    # the middle of an even-sized image lies between pixels: no ray is exactly on-axis
    _, d = image_rays(K, torch.eye(4), 8, 6)
    assert torch.all(d[:, 0].abs() > 1e-6)


def test_torch_rays_match_the_numpy_camera():
    cam = Camera(8, 6, 5.0, 5.5, 4.1, 2.9)
    K = torch.tensor(cam.K, dtype=torch.float64)
    _, d = image_rays(K, torch.eye(4, dtype=torch.float64), 8, 6)
    assert np.allclose(d.numpy(), camera_rays(cam).reshape(-1, 3), atol=1e-9)


def test_downscaled_render_keeps_the_field_of_view():
    K = _K(346, 260, 200.0)
    _, full = image_rays(K, torch.eye(4), 346, 260)
    _, half = image_rays(scale_intrinsics(K, 0.5), torch.eye(4), 173, 130)
    # the outermost pixel edges coincide: corner rays differ by at most half a coarse pixel
    cf, ch = full.reshape(260, 346, 3)[0, 0], half.reshape(130, 173, 3)[0, 0]
    assert torch.acos((cf * ch).sum()) < 1.0 / 100.0
    span_full = torch.acos((full[0] * full[-1]).sum())
    span_half = torch.acos((half[0] * half[-1]).sum())
    assert abs(float(span_full - span_half)) < 0.01


def test_composite_matches_reference_with_gradients():
    g = torch.Generator().manual_seed(0)
    sigma = torch.rand(4, 7, generator=g, dtype=torch.float64).requires_grad_()
    rad = torch.rand(4, 7, 3, generator=g, dtype=torch.float64).requires_grad_()
    delta = torch.rand(4, 7, generator=g, dtype=torch.float64)
    a, wa = composite(sigma, rad, delta)
    b, wb = composite_reference(sigma, rad, delta)
    assert torch.allclose(a, b) and torch.allclose(wa, wb)
    ga = torch.autograd.grad(a.sum(), (sigma, rad))
    gb = torch.autograd.grad(b.sum(), (sigma, rad))
    assert all(torch.allclose(x, y) for x, y in zip(ga, gb, strict=True))


def test_monotone_crf_stays_increasing_for_any_weights():
    crf = CRF(monotone=True)
    with torch.no_grad():
        for p in crf.parameters():
            p.normal_(0, 3)
    assert monotonicity(crf.curve(torch.linspace(-20, 20, 400))) == 1.0
    free = CRF(monotone=False)
    with torch.no_grad():
        for p in free.parameters():
            p.normal_(0, 3)
    assert monotonicity(free.curve(torch.linspace(-20, 20, 400))) < 1.0


def test_every_crf_head_is_trained_by_its_channel():
    # the authors' code regularised heads it never used; here channel c drives head c only
    crf = CRF()
    x = torch.zeros(5, 3)
    x[:, 2] = 1.0
    crf(x)[:, 2].sum().backward()
    assert crf.w1.grad[2].abs().sum() > 0
    assert crf.w1.grad[:2].abs().sum() == 0
    crf.zero_grad()
    with torch.no_grad():
        crf.b2.fill_(1.0)  # G(0) != 0.5 on every channel: L_u must pull every head
    unit_exposure_loss(crf).backward()
    assert torch.all(crf.b2.grad.abs() > 0)


def test_log_convexity_passes_the_simulators_responses_and_charges_a_steepening_knee():
    s = np.linspace(-14.0, -4.0, 201)  # ln(R dt): from below the shadows to past white
    step = float(s[1] - s[0])
    for name in CRFS:  # gamma curves: ln G linear; the film-like curve: concave; all clip at 1
        ln_g = torch.log(torch.tensor(crf_table(name, 1.0, s)))
        assert float(log_convexity(ln_g, step)) < 1e-8, name
    # the shape session 23's default run learned under-exposed: right in the shadows, then
    # steeper in log as the exposure rises (a squeezed bright range in the field)
    knee = np.interp(s, [-12, -10, -9, -8, -7, -6], [0.051, 0.104, 0.214, 0.613, 0.930, 0.979])
    ln_knee = torch.log(torch.tensor(knee))[:, None]
    assert float(log_convexity(ln_knee, step)) > 1e-2


def test_the_shape_prior_straightens_a_knee_in_the_learned_crf():
    s = torch.linspace(-4.0, 4.0, 81)
    knee = torch.sigmoid(2.0 * s - 3.0) * 0.6 + 0.4 * torch.sigmoid(0.5 * s)  # a late, steep rise
    crf = CRF()
    opt = torch.optim.Adam(crf.parameters(), lr=2e-2)

    def fit(steps: int, w: float) -> float:
        for _ in range(steps):
            opt.zero_grad()
            g = crf(s[:, None].expand(-1, 3))
            loss = (g - knee[:, None]).pow(2).mean() + w * crf_log_convexity(crf, -4.0, 4.0)
            loss.backward()
            opt.step()
        return float(crf_log_convexity(crf, -4.0, 4.0).detach())

    before = fit(400, 0.0)
    assert before > 1e-3  # the knee is learned
    after = fit(400, 1.0)
    assert after < before / 4
    assert monotonicity(crf.curve(s)) == 1.0


def test_the_read_noise_mean_matches_monte_carlo_and_g_reaches_zero():
    crf = CRF(read_noise=True)
    s = torch.linspace(-8.0, 2.0, 11)[:, None].expand(-1, 3)
    with torch.no_grad():
        crf.ln_noise.fill_(math.log(0.05))
        n = torch.randn(20_000, 1, 1, generator=torch.Generator().manual_seed(0)) * 0.05
        x = (s.exp()[None] + n).clamp(min=1e-30)  # clipped at zero, where G is 0
        mc = crf(x.log().reshape(-1, 3)).reshape(x.shape).mean(0)
        assert float((crf.observed(s) - mc).abs().max()) < 0.003
        assert float(crf(torch.full((1, 3), -200.0)).abs().max()) < 1e-6
    plain = CRF()
    assert torch.equal(plain.observed(s), plain(s))


def test_the_read_noise_model_keeps_the_noise_floor_out_of_the_response():
    """Frames record the mean of G(max(0, x + n)): at the dark end that floor lies above G(x).
    A plain CRF fitted to it learns the floor as a toe; with read_noise, G keeps the true dark
    end and the noise std is recovered (the simulator's gamma-2.2 response and read noise)."""
    x_mid, sigma = 0.5**2.2, 0.006  # G(0) = 0.5 puts unit exposure at x_mid of white
    x = np.exp(np.linspace(np.log(1e-4), 0.0, 120))
    z = np.array([NormalDist().inv_cdf((k + 0.5) / 2000) for k in range(2000)])
    mean = apply_crf("gamma2.2", x[:, None] + sigma * z[None]).mean(1)  # what frames record
    s = torch.tensor(np.log(x / x_mid), dtype=torch.float32)[:, None].expand(-1, 3)
    target = torch.tensor(mean, dtype=torch.float32)[:, None].expand(-1, 3)
    dark = torch.tensor(x < 2e-3)
    truth = torch.tensor(apply_crf("gamma2.2", x), dtype=torch.float32)[dark, None]

    def fit(read_noise: bool) -> tuple[float, CRF]:
        crf = CRF(read_noise=read_noise)
        opt = torch.optim.Adam(crf.parameters(), lr=2e-2)
        for _ in range(500):
            opt.zero_grad()
            (crf.observed(s) - target).pow(2).mean().backward()
            opt.step()
        with torch.no_grad():
            return float((crf(s[dark]) - truth).pow(2).mean().sqrt()), crf

    plain, _ = fit(False)
    modelled, crf = fit(True)
    assert plain > 0.01  # the toe: 0.014 RMS, up to 0.022 above the truth (0.0019 modelled)
    assert modelled < plain / 4
    assert torch.allclose(crf.ln_noise.detach().exp() * x_mid, torch.tensor(sigma), rtol=0.25)


def test_event_loss_uses_each_pixels_bayer_channel():
    li = torch.zeros(2, 3)
    lj = torch.zeros(2, 3)
    lj[:, 1] = 0.3  # only green brightened, by one threshold
    counts = torch.tensor([0.0, 1.0])
    channel = torch.tensor([0, 1])  # an R pixel saw no event, a G pixel saw one
    assert float(event_loss(li, lj, channel, counts, 0.3)) == pytest.approx(0.0, abs=1e-9)
    wrong = torch.tensor([1, 0])
    # in log-radiance units: each pixel is off by one threshold, 0.3
    assert float(event_loss(li, lj, wrong, counts, 0.3)) == pytest.approx(0.09)


def test_a_mono_sensors_event_loss_weighs_every_channel():
    """channel None (a mono DAVIS346): one event says each of the three channels rose by a
    threshold, so a field that lifted R alone is off on G and B; sample weights still apply."""
    li, lj = torch.zeros(2, 3), torch.zeros(2, 3)
    lj[:, 0] = 0.3  # R brightened by one threshold, G and B not
    one = torch.ones(2)
    assert float(event_loss(li, lj, None, one, 0.3)) == pytest.approx(2 * 0.09 / 3)
    every = torch.full((2, 3), 0.3)
    assert float(event_loss(li, every, None, one, 0.3)) == pytest.approx(0.0, abs=1e-9)
    w = torch.tensor([2.0, 0.0])
    assert float(event_loss(li, lj, None, one, 0.3, weight=w)) == pytest.approx(0.06)


def test_expected_event_change_matches_the_simulators_pixels():
    """A pixel whose reference level sits at an offset uniform within +-theta fires on average
    expected_event_change(d) / theta events for a change d: checked against the simulator's
    event generator (no threshold spread, no refractory period)."""
    theta, n = 0.3, 200_000
    rng = np.random.default_rng(0)
    for d in (0.05, 0.15, 0.29, 0.45, 1.0, -0.2, -0.75):
        log0 = np.zeros((1, n))
        gen = EventGenerator(log0, 0.0, rng, theta=theta, theta_sigma=0.0, refractory_us=0.0)
        gen.ref = rng.uniform(-theta, theta, n)  # log0 - ref: the offset, uniform in +-theta
        gen.step(1000.0, log0 + d)
        ev = gen.events()
        mean = theta * float(ev["p"].astype(np.int64).sum()) / n
        want = float(expected_event_change(torch.tensor(d), theta))
        assert mean == pytest.approx(want, abs=0.005), d
    # the loss takes it when asked: a change of 0.2 with no event costs (0.2 / 2)^2, not 0.2^2
    li, lj = torch.zeros(1, 3), torch.full((1, 3), 0.2)
    ch, zero = torch.tensor([1]), torch.zeros(1)
    assert float(event_loss(li, lj, ch, zero, theta)) == pytest.approx(0.04)
    assert float(event_loss(li, lj, ch, zero, theta, expected_count=True)) == pytest.approx(0.01)


def test_the_event_reading_starts_at_the_expected_change_and_stays_increasing():
    theta = 0.3
    r = EventReading(theta)
    small, large = torch.tensor([0.01, -0.01]), torch.tensor([3.0, -3.0])
    with torch.no_grad():
        assert torch.allclose(r(small), expected_event_change(small, theta), rtol=1e-3)
        assert torch.allclose(r(large), expected_event_change(large, theta), rtol=1e-3)
        assert r.summary() == pytest.approx({"large_loss": 0.5, "small_slope": 0.5})
        d = torch.linspace(-2, 2, 401)
        for raw in ((-4.0, 4.0), (4.0, 4.0), (4.0, -4.0), (-1.0, 2.0)):
            r.raw_loss.fill_(raw[0])
            r.raw_ratio.fill_(raw[1])
            g = r(d)
            assert (g.diff() > 0).all() and torch.allclose(g, -r(-d))  # increasing, odd
    # started near the plain count: a small change reads 0.95 of itself, a large one loses a /
    # theta = 0.5 only beyond b = 10 thresholds
    near = EventReading(theta, start_slope=0.95)
    assert near.summary() == pytest.approx({"large_loss": 0.5, "small_slope": 0.95})
    with torch.no_grad():
        assert torch.allclose(near(small), 0.95 * small, rtol=1e-3)
    with pytest.raises(ValueError, match="start_slope"):
        EventReading(theta, start_slope=1.0)


def test_the_event_reading_learns_how_short_a_recording_reads():
    """Counts drawn from a reading that loses 0.35 of a threshold on large changes and reads
    small ones at 0.2 of themselves: fitted through event_loss with the changes known (as the
    frames fix them), the reading recovers both numbers."""
    theta = 0.3
    gen = torch.Generator().manual_seed(0)
    truth = EventReading(theta)
    with torch.no_grad():  # a / theta = 0.35, a / b = 0.8
        truth.raw_loss.fill_(float(np.log(0.35 / 0.65)))
        truth.raw_ratio.fill_(float(np.log(0.8 / 0.2)))
    n = 20_000
    d = theta * torch.randn(n, generator=gen) * 2
    mean = truth(d).detach() / theta  # mean count; drawn around it
    counts = torch.floor(mean + torch.rand(n, generator=gen))
    li, lj = torch.zeros(n, 3), torch.zeros(n, 3)
    lj[:, 1] = d
    ch = torch.ones(n, dtype=torch.long)
    fit = EventReading(theta)
    opt = torch.optim.Adam(fit.parameters(), lr=0.05)
    for _ in range(400):
        opt.zero_grad()
        event_loss(li, lj, ch, counts, theta, reading=fit).backward()
        opt.step()
    got = fit.summary()
    assert got["large_loss"] == pytest.approx(0.35, abs=0.03)
    assert got["small_slope"] == pytest.approx(0.2, abs=0.05)


def test_the_polarity_balance_reads_a_swing_back_to_its_start_as_no_change():
    """ON thresholds of 0.24 and OFF of 0.36 (a ratio of 1.5 around theta 0.3): a rise of 3 log
    units sends 12 events and the fall back 8, a net +4 that the plain count reads as a change
    of 1.2. At r = 1 the balance is the plain count; at r = 1.5 it reads the swing as 0."""
    gen = EventGenerator(
        np.zeros((1, 1)), 0.0, np.random.default_rng(0), 0.3, 0.0, 0.0, theta_off_ratio=1.5
    )
    gen.step(1000.0, np.full((1, 1), 3.0))
    gen.step(2000.0, np.zeros((1, 1)))
    p = gen.events()["p"].astype(np.int64)
    counts, total = torch.tensor([float(p.sum())]), torch.tensor([float(len(p))])
    assert (int((p > 0).sum()), int((p <= 0).sum())) == (12, 8)
    b = PolarityBalance()
    with torch.no_grad():
        assert b.summary() == {"off_over_on": 1.0}
        assert float(b(counts, total)) == pytest.approx(4.0)
        b.raw.fill_(math.atanh(math.log(1.5) / math.log(PolarityBalance.MAX_RATIO)))
        assert b.summary()["off_over_on"] == pytest.approx(1.5)
        assert float(b(counts, total)) == pytest.approx(0.0, abs=1e-6)


def test_the_polarity_balance_learns_the_sensors_threshold_ratio():
    """Pixels swung up and down by random amounts on a sensor whose OFF thresholds are 1.5x its
    ON ones (references at random offsets): fitted through event_loss
    to the change each pixel's reference level made (what its events measure; the reading's
    shortfall at the ends is EventReading's to learn), the balance finds the ratio."""
    n, theta = 20_000, 0.3
    rng = np.random.default_rng(1)
    gen = EventGenerator(np.zeros((1, n)), 0.0, rng, theta, 0.0, 0.0, theta_off_ratio=1.5)
    start = rng.uniform(-0.3, 0.3, n)
    gen.ref = start.copy()
    up, down = rng.uniform(0, 2, n), rng.uniform(0, 2, n)
    gen.step(1000.0, up[None])
    gen.step(2000.0, (up - down)[None])
    ev = gen.events()
    counts = torch.from_numpy(np.bincount(ev["x"], ev["p"].astype(np.float64), n)).float()
    total = torch.from_numpy(np.bincount(ev["x"], minlength=n)).float()
    li, lj = torch.zeros(n, 3), torch.zeros(n, 3)
    lj[:, 1] = torch.from_numpy(gen.ref - start).float()
    ch = torch.ones(n, dtype=torch.long)
    fit = PolarityBalance()
    opt = torch.optim.Adam(fit.parameters(), lr=0.05)
    for _ in range(300):
        opt.zero_grad()
        event_loss(li, lj, ch, fit(counts, total), theta).backward()
        opt.step()
    assert fit.summary()["off_over_on"] == pytest.approx(1.5, rel=0.01)


def test_the_threshold_scale_learns_the_sensors_threshold_from_two_exposures():
    """A sensor of threshold 0.45 read as 0.3: 400 pixels seen in two frames, the second at
    twice the first's exposure, through a smooth response; each pixel's log radiance, the CRF
    and the threshold's scale fitted to the frames (L_c) and the counts (L_e). The exposure step
    is ln 2 whatever the field's scale, so the scale that fits both is the sensor's: the
    threshold moves from 0.3 to near 0.45 (0.434 when written; counts rounded, the CRF an MLP)."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    n, theta_true, theta_given = 400, 0.45, 0.3
    ln_r = torch.randn(2, n, generator=g) - 0.5  # [2 frames, n pixels], one channel
    counts = torch.round((ln_r[1] - ln_r[0]) / theta_true)
    ln_dt = torch.log(torch.tensor([1.0, 2.0]))[:, None]
    ldr = torch.sigmoid(1.3 * (ln_r + ln_dt)).reshape(-1, 1).expand(-1, 3)
    field = torch.nn.Parameter(torch.zeros(2, n))
    crf, scale = CRF(), ThresholdScale()
    assert scale.summary(theta_given) == {"theta": pytest.approx(0.3), "factor": 1.0}
    opt = torch.optim.Adam([field, *crf.parameters(), *scale.parameters()], lr=0.05)
    ch = torch.zeros(n, dtype=torch.long)
    for _ in range(3000):
        opt.zero_grad()
        li, lj = (field[k][:, None].expand(n, 3) for k in (0, 1))
        l_e = event_loss(li, lj, ch, counts, theta_given, scale=scale.factor())
        l_c = frame_loss(crf((field + ln_dt).reshape(-1, 1).expand(-1, 3)), ldr)
        (l_e + l_c + 0.5 * unit_exposure_loss(crf)).backward()
        opt.step()
    assert scale.summary(theta_given)["theta"] == pytest.approx(theta_true, abs=0.03)


def test_the_linear_response_is_a_line_through_the_origin_clipped_at_white():
    """G(0) = 0.5 (as L_u asks), doubling the exposure doubles G below white, 1 above; where it
    clips, a pixel rendered above white whose frame is not is still pulled down."""
    crf = LinearCRF()
    x = torch.tensor([[0.0, 0.0, 0.0], [math.log(0.5)] * 3, [1.0] * 3])
    y = crf(x)
    assert torch.allclose(y[0], torch.full((3,), 0.5)) and torch.allclose(y[1], y[0] / 2)
    assert torch.all(y[2] == 1.0)
    assert float(unit_exposure_loss(crf).detach()) == pytest.approx(0.0, abs=1e-12)
    assert monotonicity(crf.curve(torch.linspace(-20, 20, 400))) == 1.0
    ln_r = torch.full((1, 3), 1.0, requires_grad=True)  # G = e^1 / 2 = 1.36: clipped to 1
    frame_loss(crf.observed(ln_r), torch.full((1, 3), 0.9)).backward()
    assert torch.all(ln_r.grad > 0)  # descent lowers it
    ln_r.grad = None
    frame_loss(crf.observed(ln_r), torch.ones(1, 3)).backward()  # a clipped frame: no pull
    assert torch.all(ln_r.grad == 0)


def test_hdr_metrics_scale_fit_and_identity():
    rng = np.random.default_rng(0)
    gt = np.exp(rng.normal(0, 2, (16, 16, 3))).astype(np.float32)
    m = hdr_metrics(gt, gt)
    assert m["hdr_psnr"] == float("inf") and m["hdr_ssim"] == pytest.approx(1.0)
    pred = gt / 7.0
    assert fit_scale(pred, gt) == pytest.approx(7.0, rel=1e-5)
    m = hdr_metrics(pred, gt)
    assert m["hdr_psnr"] > 80 and m["hdr_psnr_raw"] < 30
    assert m["hdr_lpips"] == "n/a"  # 16 x 16: too small for LPIPS (tests/evhdr/test_lpips.py)


def test_two_pass_render_matches_the_full_render():
    """Radiance evaluated only where a sample's weight exceeds 1e-4 changes the rendered
    radiance by at most the skipped weight; gradients reach the density and the radiance."""
    from evhdr.fields import TensorVMField
    from evhdr.model import EvHDRModel

    torch.manual_seed(0)
    field = TensorVMField(res=16, log_radiance_bias=0.0)
    with torch.no_grad():  # dense enough that each ray turns opaque partway
        for p in [*field.sigma_vm.planes, *field.sigma_vm.lines]:
            p.add_(0.5)
    aabb = torch.tensor([[-1.0, -1, -1], [1, 1, 1]])
    model = EvHDRModel(field, aabb, 0.1, 4.0, n_samples=64)
    o = torch.tensor([[0.0, 0, -2]]).expand(32, 3)
    d = torch.nn.functional.normalize(torch.randn(32, 3) * 0.2 + torch.tensor([0, 0, 1.0]), dim=-1)
    model.weight_threshold = -1.0  # every sample
    full = model.render_rays(o, d)["radiance"].detach()
    model.weight_threshold = 1e-4
    out = model.render_rays(o, d)
    skipped = out["radiance"].detach()
    assert torch.allclose(skipped, full, atol=64 * 1e-4 * float(full.max()))
    shown = (out["weights"].detach() > 1e-4).float().mean()
    assert 0.05 < shown < 0.8  # samples were skipped
    out["radiance"].sum().backward()
    assert field.sigma_vm.planes[0].grad.abs().sum() > 0
    assert field.app_vm.planes[0].grad.abs().sum() > 0


def test_distortion_loss_matches_the_double_sum_and_punishes_spread_weights():
    g = torch.Generator().manual_seed(0)
    w = torch.rand(4, 9, generator=g)
    s = torch.sort(torch.rand(4, 9, generator=g)).values
    pairs = sum(w[:, i] * w[:, j] * (s[:, i] - s[:, j]).abs() for i in range(9) for j in range(9))
    ref = (pairs + (w * w).sum(-1) / (3 * 9)).mean()
    assert torch.allclose(distortion_loss(w, s), ref, atol=1e-6)
    # the same total weight in one sample (a surface) costs less than spread along the ray
    s = torch.linspace(0, 1, 9).expand(1, 9)
    surface = torch.zeros(1, 9).index_fill(1, torch.tensor([4]), 1.0)
    fog = torch.full((1, 9), 1 / 9)
    assert distortion_loss(surface, s) < 0.2 * distortion_loss(fog, s)


def test_frame_loss_treats_a_clipped_pixel_as_a_lower_bound():
    """A recorded 1.0 says only "at least this bright": a prediction above the clip level costs
    nothing, one below it costs its shortfall to the level; unclipped pixels are plain MSE."""
    target = torch.tensor([[1.0, 0.5, 1.0]])
    pred = torch.tensor([[0.99, 0.4, 0.9]])
    assert float(frame_loss(pred, target)) == pytest.approx((0.01**2 + 0.1**2 + 0.1**2) / 3)
    assert float(frame_loss(pred, target, clip_level=0.98)) == pytest.approx(
        (0.0 + 0.1**2 + 0.08**2) / 3
    )


def test_error_by_level_finds_shadows_rendered_too_bright():
    """A render right in the highlights and twice too bright in a dark patch: the patch's band
    holds all the error and a log ratio of ln 2; the bright band has none and ratio 0."""
    gt = np.ones((1, 8, 8, 3), np.float32)
    gt[:, :4, :4] = 5e-4  # a quarter of the view at 5e-4 of the maximum
    pred = gt.copy()
    pred[:, :4, :4] *= 2
    rows = {tuple(r["level"]): r for r in error_by_level(pred, gt)}
    dark, bright = rows[(1e-4, 1e-3)], rows[(0.1, 1.0)]
    assert dark["pixels"] == pytest.approx(0.25) and bright["pixels"] == pytest.approx(0.75)
    assert dark["error"] == pytest.approx(1.0) and bright["error"] == 0.0
    assert dark["log_ratio"] == pytest.approx(np.log(2)) and bright["log_ratio"] == 0.0
    assert np.isnan(rows[(0.0, 1e-4)]["log_ratio"])  # an empty band says so
    # one global scale moves every band's ratio by its log
    rows2 = {tuple(r["level"]): r for r in error_by_level(pred, gt, scale=0.5)}
    assert rows2[(0.1, 1.0)]["log_ratio"] == pytest.approx(np.log(0.5))
    assert signed_ratio(np.log(2)) == "+0.69" and signed_ratio(float("nan")) == "n/a"


def test_above_max_reports_what_the_protocols_clip_hides():
    """A lamp rendered 1e5x too bright costs the protocol's PSNR no more than one at the
    ground truth's maximum; above_max reports its share and ratio."""
    gt = np.full((2, 8, 8, 3), 1e-2, np.float32)
    gt[:, :2, :2] = 1.0  # the lamp: 1/16 of each view, at the maximum
    at_max, blown = gt.copy(), gt.copy()
    blown[:, :2, :2] = 1e5
    assert hdr_metrics(blown[0], gt[0])["hdr_psnr_raw"] == math.inf  # the clip hides it
    none = above_max(at_max, gt)
    assert none["share"] == 0.0 and np.isnan(none["median_ratio"])
    over = above_max(blown, gt)
    assert over["share"] == pytest.approx(1 / 16) and over["median_ratio"] == pytest.approx(1e5)
    assert above_max(blown, gt, scale=1e-5)["share"] == 0.0  # after the scale, at the maximum
    gt[1] *= 4  # each view against its own maximum: view 1's lamp is 4x brighter
    assert above_max(blown, gt)["median_ratio"] == pytest.approx(np.median([1e5, 2.5e4]))


def test_log_contrast_is_the_slope_of_ln_pred_on_ln_gt():
    """A render right up to a scale reads 1; one whose log contrast is squeezed to 0.9 reads
    0.9 whatever its scale; black pixels and a stray value beyond the 99th percentile do not
    move it; a flat ground truth has no slope."""
    rng = np.random.default_rng(0)
    gt = np.exp(rng.uniform(-8, 0, (2, 16, 16, 3)))
    assert log_contrast(7.0 * gt, gt) == pytest.approx(1.0)
    squeezed = 3.0 * gt**0.9
    assert log_contrast(squeezed, gt) == pytest.approx(0.9)
    squeezed[0, 0, 0] = 0.0  # a black render: no log, left out
    gt_stray = gt.copy()
    gt_stray[1, 0, 0, 0] = 1e6  # one stray ground-truth value, rendered far too dark
    squeezed[1, 0, 0, 0] = 1e-9
    assert log_contrast(squeezed, gt_stray) == pytest.approx(0.9)
    assert np.isnan(log_contrast(gt, np.ones_like(gt)))
