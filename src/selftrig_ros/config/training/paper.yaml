# Value iteration for the paper preset: the TrainingConfig defaults (core/dp/value_iteration.py),
# the paper's online learning (one small fit per batch, Remark 3) with the step-size schedule
# lr / (1 + i / 150). With S = 15 the greedy interval is tau_max almost everywhere, the backup
# contracts by gamma^tau_max ~ 0.97 per step and the online scheme meets the stopping rule.
seed: 0
batch_size: 512
max_steps: 3000
epsilon: 1.0
patience: 10
step_decay: 150.0
