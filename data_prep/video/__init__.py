"""From 360° (equirectangular) video to per-frame gaze tables.

Modules (one concept each):
  equirect        pixel <-> angles <-> direction, gnomonic crops with seam wrap, rotations.
  faces           face detectors (Haar cascade, optional YuNet ONNX).
  seats           seats config (JSON) and seat discovery by face detection.
  l2cs            L2CS-Net gaze estimator in Flax (ResNet trunk + two binned heads).
  torch_checkpoint  restricted reader of PyTorch zip state_dicts (never imports torch).
  convert         state_dict -> Flax variables.
  world_gaze      crop-frame gaze -> world frame (via data_prep.gaze_table); who looks at whom.
  pipeline, cli   the end-to-end video -> gaze table job; the table is written with
                  data_prep.gaze_table (its format and face-relative angle convention).
"""
