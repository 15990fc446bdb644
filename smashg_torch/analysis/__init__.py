"""Analysis: what the dynamics and the syntheses are worth.

In: trained gesture models, real clips and synthesised trajectories. Out: metrics
(one-step, rollout, DTW, settling), cross-validation reports, recognition and confusion
matrices, solver comparisons, hand-validity checks, the calibration of a posterior's one-step
bands and the spread of its samples (:mod:`.calibration`), and figures (vector fields in the PCA
plane, speeds, rollouts).
"""
