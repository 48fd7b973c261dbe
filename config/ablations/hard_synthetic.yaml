# The built-in data as it was up to commit 78c16dc (issue 13): hand tremor of +-1.5 deg / +-0.3 mm at
# 1-4 Hz, no wobble, an upright probe and an arm that does not change along its length in any way
# that tells the direction of travel, C / S paths fitted into the short sweep (path_length_mm: 0) and
# half-fraction protocols (within a subject the arm decides each plane's direction). With these
# values the simulator writes byte-identical scans to that version's (the new terms draw no random
# numbers when off; checked on a tiny dataset, and the poses again after the path / protocol keys).
# Measured there (issue 13): every variant near the no-motion prediction on the test split.
#
#   snakemake --cores 2 --configfile config/ablations/hard_synthetic.yaml
simulate:
  n_subjects: 10                   # that version's 10 subjects in 5 folds, the test split a fold
  test_subjects: 0
  tremor_deg: 1.5
  tremor_mm: 0.3
  tremor_hz: [1.0, 4.0]
  wobble_deg: 0.0
  wobble_mm: 0.0
  lean_deg: [0.0, 0.0]
  habit_tilt_deg: [0.0, 0.0]
  bone_rise: [0.0, 0.0]
  tendon_echo: [0.0, 0.0]
  consistent_pennation: false
  path_length_mm: 0.0
  protocol_design: half_fraction
split:
  n_folds: 5
  train_folds: [0, 1, 2]
  val_folds: [3]
  test_folds: [4]
  test_subjects: folds
