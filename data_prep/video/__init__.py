"""From 360° (equirectangular) video to per-frame gaze tables.

Modules (one concept each):
  equirect        pixel <-> angles, gnomonic crops with seam wrap (directions and rotations
                  come from ibc_jax.geometry).
  faces           face detectors (Haar cascades on CLAHE crops with a verifier score, optional
                  YuNet ONNX) and box -> direction.
  seats           seats config (JSON), seat discovery by face detection, face-width calibration.
  seat_faces      per-seat crop matched to the face size, neighbourhood gates, frame-to-frame track.
  l2cs            L2CS-Net gaze estimator in Flax (ResNet trunk + two binned heads).
  torch_checkpoint  restricted reader of PyTorch zip state_dicts (never imports torch).
  convert         state_dict -> Flax variables.
  contact         contact sheets: per seat a strip of crops with the picked face box.
  scenes          synthetic 360° scenes from real photos with ground truth (tests, benchmarks).
  decode          OpenCV reading: open and check a video, sample, count and seek frames;
                  VideoError.
  parts           the job's resumable parts folder (a CSV part per chunk, the merge record).
  pipeline, cli   the end-to-end video -> gaze table job; the table is written with
                  data_prep.gaze.table (its format and face-relative angle convention).
"""
