"""Evaluation and inference: protocols, depth/pose/decomposition scores, exports, `evaluate` and `predict`.

protocols (which pixels, which scale), depth_eval (metrics + CIs), stratified (by illumination), decomposition
(reflectance / light field vs synthetic ground truth), pose_eval (snippet ATE, Sim(3) ATE/RPE, TUM), trajectories
(the pose net over a split's consecutive pairs, chained per sequence), export (PLY, PNGs, reports), inference (the
jitted model calls), evaluate / predict (the libraries behind the commands, plain functions), evaluate_cli /
predict_cli (the commands: arguments in, text out).
"""
