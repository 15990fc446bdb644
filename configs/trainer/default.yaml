# Gradient-descent training (models rff fine-tuning, gp, node); kernel ridge ignores it.
max_epochs: 200
lr: 0.01
weight_decay: 0.0
patience: 20            # early stopping on the validation loss
batch_size: 256
accelerator: cpu        # cpu | gpu | auto
precision: 64-true      # 64-true | 32-true
seed: ${seed}
log_dir: null           # null: <checkpoint_dir>/<gesture>/<model>/logs
progress: true          # Lightning's progress bar
val_clips: 1            # training clips per model kept for early stopping (when >= 3 clips)
