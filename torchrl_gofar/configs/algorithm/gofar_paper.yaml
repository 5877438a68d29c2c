# GoFAR, paper profile: the appendix's values (table 3, eq. 45, Algorithm 2) wherever
# they differ from the public code; everything the paper leaves open as in `gofar`
name: gofar_paper
variant: gofar
hidden: [256, 256]         # table 3: 2x256 ReLU
gamma: 0.98                # table 3 and public code
lr_actor: 5.0e-4           # table 3
lr_critic: 5.0e-4          # table 3 (value network)
lr_discriminator: 5.0e-4   # table 3 and public code (hard-coded in its Discriminator)
gradient_penalty: 0.01     # table 3 and public code
discriminator_hidden: [256, 256]  # table 3
discriminator_activation: relu  # table 3
discriminator_normalized: true   # public code: both inputs goal-normalised, penalty on normalised pairs
discriminator_schedule: interleaved  # public code: "cycle" (20 disc. steps on own batches per 20 updates); same count
goal_statistics: desired   # public code: goal normaliser from desired goals ("all": + achieved goals)
init: xavier               # public code: xavier-uniform weights, zero biases ("default": torch's)
dual_scale: 1.0              # eq. 45: (y+1)^2 / 2
actor_action_reduction: sum   # Algorithm 2: Gaussian log-likelihood sums over action dims
divergence: null           # null: the variant's (chi2_paper; kl for gofar_kl); any registered name
relabel_ratio: null        # null: the variant's (0 for GoFAR, 1.0 "future" for gofar_her)
max_weight: variant        # policy weight clip; "variant": none for chi2, 10 for KL (public code)
delay_value: true          # public code: target V(s') (false: the full dual gradient, Algorithm 2)
tau: 0.05                  # public code: polyak 0.95 ...
target_update_every: 20    # ... applied once per 20 updates
