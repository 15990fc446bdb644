"""Analysis: what the dynamics and the syntheses are worth.

In: trained gesture models, real clips and synthesised trajectories. Out: metrics
(one-step, rollout, DTW, settling), cross-validation reports, recognition and confusion
matrices, solver comparisons, hand-validity checks, and figures (vector fields in the PCA
plane, speeds, rollouts).
"""
