"""The static HTML report of a pipeline run (runs/<name>/report.html): no server, images
referenced relative to the run folder."""

from __future__ import annotations

import html
import json
import os
from pathlib import Path

import h5py
import numpy as np

from evhdr.metrics import LEVEL_CAPTION, LEVEL_HEADER, level_cells


def _manifest(run_dir: Path, stage: str) -> dict:
    p = run_dir / stage / "manifest.json"
    return json.loads(p.read_text()) if p.exists() else {}


def _fmt(v) -> str:
    return f"{v:.3f}" if isinstance(v, float) else html.escape(str(v))


def _table(rows: list[tuple[str, object]]) -> str:
    body = "".join(f"<tr><th>{html.escape(k)}</th><td>{_fmt(v)}</td></tr>" for k, v in rows)
    return f"<table>{body}</table>"


def _level_html(rows: list[dict]) -> str:
    """The eval's by_level rows: where the HDR error sits by the ground truth's level."""
    head = "".join(f"<th>{h}</th>" for h in LEVEL_HEADER)
    body = "".join(
        "<tr>" + "".join(f"<td>{c}</td>" for c in level_cells(r)) + "</tr>" for r in rows
    )
    return (
        f"<h2>Where the error sits</h2><p>{html.escape(LEVEL_CAPTION)}</p>"
        f"<table><tr>{head}</tr>{body}</table>"
    )


def write_report(run_dir: Path, stage_dir: Path) -> Path:
    """``run_dir/report.html`` from what the stages wrote (a section per stage that has
    something to show), written whole or not at all; its SHA-256 into ``stage_dir``."""
    run_dir = Path(run_dir)
    parts = [f"<h1>evhdr run: {html.escape(run_dir.name)}</h1>"]
    stages = ("record", "poses", "slice", "train", "export", "evaluate")
    parts.append(
        "<h2>Stages</h2>"
        + _table([(s, f"{_manifest(run_dir, s).get('wall_s', 'n/a')} s") for s in stages])
    )
    parts += _metrics_html(run_dir / "evaluate" / "metrics.json")
    parts += _training_html(_manifest(run_dir, "train").get("info", {}))
    poses = _manifest(run_dir, "poses").get("info", {})
    if poses:
        parts.append("<h2>Pose registration</h2>" + _table(list(poses.items())))
    rec = _manifest(run_dir, "record").get("info", {}).get("summary", {})
    if rec:
        parts.append("<h2>Recording</h2>" + _table(list(rec.items())))
    parts += _events_html(run_dir / "slice" / "dataset.h5")
    parts += _views(run_dir)
    doc = (
        "<!doctype html><html><head><meta charset='utf-8'><title>evhdr report</title>"
        "<style>body{font-family:sans-serif;margin:2em}img{image-rendering:pixelated;"
        "margin:2px}table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px;"
        "text-align:left}</style></head><body>" + "\n".join(parts) + _SLIDER_JS + "</body></html>"
    )
    out = run_dir / "report.html"
    tmp = run_dir / ".report.html.partial"
    tmp.write_text(doc)
    os.replace(tmp, out)
    import hashlib

    (stage_dir / "report.sha256").write_text(hashlib.sha256(doc.encode()).hexdigest())
    return out


def _metrics_html(path: Path) -> list[str]:
    """The evaluate stage's metrics.json: the mean figures, the fitted scale, what the
    protocol's clip hides, the pose alignment, the error by level; the recorded frames'."""
    if not path.exists():
        return []
    m = json.loads(path.read_text())
    parts = []
    if "mean" in m:
        rows = [(f"{k} ({m['set']} views)", v) for k, v in m["mean"].items()]
        rows += [("global scale fitted to GT", m["scale"])]
        if m.get("above_max", {}).get("share", 0) > 0:  # what the protocol's clip hides
            a = m["above_max"]
            rows += [
                (
                    "rendered values above the GT maximum (clipped, not charged)",
                    f"{100 * a['share']:.2f}%, median {a['median_ratio']:.3g}x it",
                )
            ]
        if isinstance(m.get("log_contrast"), float):  # "nan" in the JSON: left out
            rows += [("log contrast (ln pred on ln GT; 1 = the truth's)", m["log_contrast"])]
        rows += [(f"pose alignment {k}", v) for k, v in m["alignment"].items()]
        parts.append(
            "<h2>Metrics (HDR-NeRF protocol; hdr_psnr after one global scale, "
            "hdr_psnr_raw without)</h2>" + _table(rows)
        )
    if m.get("by_level"):
        parts.append(_level_html(m["by_level"]))
    if "frames" in m:  # evhdr.frames_eval, with or without ground truth
        f = m["frames"]
        rows = [(f"{k} ({f['set']} frames)", v) for k, v in f["mean"].items()]
        parts.append(
            "<h2>Recorded frames (each rendered at its pose, exposure and blur through the "
            "learned CRF; a prediction at or above a frame's clip counts as right there)</h2>"
            + _table(rows)
        )
    return parts


def _training_html(tr: dict) -> list[str]:
    """The train stage's manifest info: steps, time, the weights the run used, final losses."""
    if not tr:
        return []
    rows = [(k, tr[k]) for k in ("steps", "elapsed_s") if k in tr]
    # small figures: three significant digits, not three decimals
    if "w_dist" in tr:
        rows.append(("distortion weight used", f"{tr['w_dist']:.3g}"))
    if "w_event" in tr:
        rows.append(("event weight used", f"{tr['w_event']:.3g}"))
    rows += [(f"final {k}", f"{tr[k]:.3g}") for k in ("loss", "L_e", "L_c", "L_u") if k in tr]
    if tr.get("skipped_steps"):  # TrainConfig.nonfinite_skip
        rows.append(("steps skipped (loss or gradient not finite)", tr["skipped_steps"]))
    rows += _learned_rows(tr)
    return ["<h2>Training</h2>" + _table(rows)]


def _learned_rows(tr: dict) -> list[tuple[str, str]]:
    """What the run learned of the sensor (``Trainer.learned``), where a setting learned it."""
    rows = []
    if r := tr.get("event_reading"):
        rows.append(
            (
                "event reading learned (a large change's loss in thresholds; small-change slope)",
                f"{r['large_loss']:.3g}; {r['small_slope']:.3g}",
            )
        )
    if b := tr.get("polarity_balance"):
        rows.append(("OFF / ON threshold ratio learned", f"{b['off_over_on']:.3g}"))
    if t := tr.get("threshold"):
        rows.append(
            (
                "contrast threshold learned (log units)",
                f"{t['theta']:.3g} ({t['factor']:.3g} x the theta sliced with)",
            )
        )
    return rows


def _events_html(ds: Path) -> list[str]:
    """The sliced dataset's events: intra-exposure events per frame, and the sum of |count|
    of each shortest inter-frame window."""
    if not ds.exists():
        return []
    with h5py.File(ds) as f:
        counts = f["inter/counts"]
        pairs = f["inter/pairs"][:]
        sums = [int(np.abs(counts[k]).sum()) for k in range(len(pairs))]
        intra = f["intra/n_events"][:]
        silent = f.attrs.get("clipped_silent_share")  # datasets sliced before session 62 lack it
        rate = f.attrs.get("background_rate_hz")  # nor these before session 77
        allowance = int(f.attrs.get("silent_allowance", 0))
    steps = pairs[:, 1] - pairs[:, 0]
    # the longer windows overlap the shortest: one row per window (none for one frame)
    short = steps == (steps.min() if len(steps) else 0)
    rows = "".join(
        f"<tr><td>{a}&rarr;{b}</td><td>{s}</td></tr>"
        for (a, b), s, k in zip(pairs, sums, short, strict=True)
        if k
    )
    if len(pairs):
        ks = ", ".join(str(int(k)) for k in sorted(set(steps.tolist())))
        windows = f"{len(pairs)} inter-frame pairs of steps {ks} frames, the "
        windows += f"{int(short.sum())} shortest below"
    else:
        windows = "0 inter-frame pairs (a single frame has no window between frames)"
    clipped = ""
    if silent is not None:
        beyond = f" beyond the background activity's ({allowance} or fewer)" if allowance else ""
        clipped = (
            f"<p>pixels clipped in every frame that send no event{beyond}: {float(silent):.1%} "
            "(their HDR is only a lower bound, the clip)</p>"
        )
    if rate is not None:
        clipped += (
            "<p>background activity, read where the frames are still: not measurable</p>"
            if np.isnan(rate)
            else "<p>background activity, read where the frames are still: at most "
            f"{float(rate):.3g} events per pixel per second</p>"
        )
    return [
        "<h2>Events per window</h2><p>intra-exposure events per frame: "
        f"median {int(np.median(intra))}, max {int(intra.max())}; {windows}</p>{clipped}"
        f"<table><tr><th>pair</th><th>sum |count|</th></tr>{rows}</table>"
    ]


# each exposure slider swaps its LDR image and label (data in the slider's data-views)
_SLIDER_JS = """<script>
for (const el of document.querySelectorAll("input[data-views]")) {
  const v = JSON.parse(el.dataset.views);
  el.addEventListener("input", () => {
    document.getElementById(el.dataset.target).src = v.srcs[el.value];
    document.getElementById("lab_" + el.dataset.target).textContent = v.labels[el.value];
  });
}
</script>"""


def _views(run_dir: Path) -> list[str]:
    parts = []
    for v in ("test", "train", "path"):
        folder = run_dir / "export" / v
        if not folder.exists():
            continue
        previews = sorted((folder / "preview").glob("*.png"))[:12]
        rel = [p.relative_to(run_dir).as_posix() for p in previews]
        parts.append(
            f"<h2>HDR views ({v}), mu-law tone-mapped</h2>"
            + "".join(f"<img src='{r}' width='240' alt='{html.escape(Path(r).stem)}'>" for r in rel)
        )
        if previews:
            stem = previews[0].stem
            ldr = sorted(
                (folder / "ldr").glob(f"{stem}_*us.png"),
                key=lambda p: int(p.stem.rsplit("_", 1)[1][:-2]),
            )
            srcs = [p.relative_to(run_dir).as_posix() for p in ldr]
            labels = [p.stem.rsplit("_", 1)[1] for p in ldr]
            if srcs:
                data = html.escape(json.dumps({"srcs": srcs, "labels": labels}))
                parts.append(
                    f"<h3>LDR at several exposures ({html.escape(stem)})</h3>"
                    f"<input type='range' min='0' max='{len(srcs) - 1}' value='0' "
                    f'data-target="ldr_{v}" data-views="{data}"> '
                    f"<span id='lab_ldr_{v}'>{html.escape(labels[0])}</span>"
                    f"<br><img id='ldr_{v}' src='{srcs[0]}' width='480' alt='LDR'>"
                )
        if (folder / "crf.png").exists():
            parts.append(
                "<h3>Learned CRF</h3><img src='"
                f"{(folder / 'crf.png').relative_to(run_dir).as_posix()}' alt='CRF'>"
            )
        if (folder / "path.mp4").exists():
            parts.append(
                "<h3>Camera path</h3><video controls src='"
                f"{(folder / 'path.mp4').relative_to(run_dir).as_posix()}'></video>"
            )
    return parts
