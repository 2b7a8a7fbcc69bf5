# The default pipeline: simulate a DAVIS346C recording of the built-in scene (over-exposed
# preset), then run every stage on it exactly as on a real recording: replay through the
# capture loop, COLMAP poses, slicing, training, export, evaluation against the simulator's
# ground truth, report. Outputs: runs/default/. Relative paths resolve against this file.
# Every key is documented where its settings class declares it (capture/sim/config.py,
# reconstruct/config.py, evhdr/config.py, evhdr/pipeline_config.py).
name: default
source:
  kind: sim            # sim | recording | davis
  sim:
    preset: over-exposed
    scene: desk
    duration_s: 2.0
    width: 346
    height: 260
    seed: 0
  # with kind: davis, the camera settings (capture/davis.py, CaptureSettings):
  # capture: {exposure_us: 10000, frame_interval_us: 33333, color_mode: DEFAULT, imu: true,
  #           ba_filter_us: null, biases: {}, alternate_exposure: 1.0, alternate_period: 1}
  # serial: null
calibration:
  camera: null         # null with a simulated source: the simulator's intrinsics
poses:
  kind: colmap         # colmap | file
  frames: 35
slice:
  pair_steps: [1, 2, 4, 8, 16]   # even steps join training frames when every other is held out
train:
  field: tensorf
  minutes: 8
  iters: 2000
  holdout_every: 2     # every other frame is a novel (test) view, as in the paper (17 of 35)
export:
  views: [test, path]
  exposures: [2.5ms, 10ms, 40ms]
evaluate:
  gt: auto
  views: test

profiles:
  quick:               # evhdr run pipeline.yaml --profile quick: a few minutes
    name: quick
    source:
      sim: {width: 173, height: 130}
    # the default schedule scaled to 1200 steps of 2000 (L_e in over steps 180-360, the grid
    # grown until 360, empty space skipped from 360): the default's would end as a short run does
    train: {minutes: 4, iters: 1200, event_warmup: [180, 360], upsample_at: [90, 180, 270, 360],
            occupancy_every: 120}
  # the default recording changed in one thing each, for the checks of docs/benchmarks.md that
  # the quick benchmark suite makes at 96 x 72 (each about as long as the default run)
  gamma5:              # a gamma-1/5 camera response (the paper's Fig. 10): the learned CRF
    name: gamma5
    source:
      sim: {crf: gamma5}
  quarter-exposure:    # a quarter of the default exposure: HDR consistency across exposures
    name: quarter-exposure
    source:
      sim: {exposure_us: 2500}
  blur:                # the paper's blur dataset: long exposures, fast shaky motion
    name: blur
    source:
      sim: {preset: blur}
    poses: {deblur: true}   # COLMAP on frames deblurred by their events (as for any blurred recording)
  under-exposed:       # the paper's under-exposed dataset: short exposures, more read noise
    name: under-exposed
    source:
      sim: {preset: under-exposed}
  mono:                # a mono DAVIS346: one-channel frames and events of the grey radiance
    name: mono
    source:
      sim: {pixel_arrangement: MONO}
  linear:              # a sensor whose frames are its linear read-out, trained with a linear G
    name: linear
    source:
      sim: {crf: linear}
    train: {crf_model: linear}
