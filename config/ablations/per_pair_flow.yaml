# The paper's flow prior: each frame pair's optical flow only, without the mean flow of the last
# `training.architecture.flow_context` pairs that the default adds (issue 13). Every flow-using
# variant then sees the 7 frames of its window and nothing before them, which on the built-in data
# is too short to tell the direction of a Per sweep (docs/simulator.md, "Direction needs context").
# Measured with it (commit b8b5291, the default before the context, 3 seeds, test GPE score):
# CNN-OF 0.494, UltrasOM 0.439, + optical flow 0.421, + Mamba 0.416, UltrasODM 0.389 (README).
#
#   snakemake --cores 2 --configfile config/ablations/per_pair_flow.yaml
training:
  architecture:
    flow_context: 0
