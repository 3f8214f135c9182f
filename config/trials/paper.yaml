# The paper's acquisition campaign (Sec. III-IV): 24 trials without payload (3465 samples in all) and
# 26 with 5/10/20/50 g payloads (6052 samples), C- and S-shapes alternating, 120 Hz.
name: paper
generate:
  seed: 0
  no_payload_trials: 24
  no_payload_samples: 3465
  payload_trials: 26
  payload_samples: 6052
  payloads_g: [5, 10, 20, 50]
  peak_range: [1.5, 4.4]
