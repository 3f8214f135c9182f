# A short campaign for the demo and tests: one C-shape and one S-shape trial, 4 s each at 120 Hz.
name: demo
trials:
  - {id: demo-C-000, shape: C, direction_deg: 30, peak_tension: 3.0, samples: 480, steps: 3}
  - {id: demo-S-001, shape: S, direction_deg: 200, peak_tension: 2.5, distal_ratio: 0.8, samples: 480, steps: 3}
