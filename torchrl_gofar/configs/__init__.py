"""The YAML defaults of the training recipe (the one copy; see torchrl_gofar.training.defaults)."""
