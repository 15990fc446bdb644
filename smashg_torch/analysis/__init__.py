"""Analysis figures: vector fields in the PCA plane, synthesised trajectories, speeds."""
