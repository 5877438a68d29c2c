# GoFAR (KL), table 7: KL divergence (stable log-mean-exp dual, weights exp(y)/E[exp y]
# clipped at 10); divergence=kl_public is the public code's unstable form (unshifted
# log(mean(exp(y))), weights exp(y) clipped at 10)
name: gofar_kl
variant: gofar_kl
hidden: [256, 256, 256]    # public code: 3x256 ReLU (table 3: 2 layers)
gamma: 0.98                # table 3 and public code
lr_actor: 1.0e-3           # public code (train.py leaves GoFAR at 1e-3; table 3: 5e-4)
lr_critic: 1.0e-3          # public code (table 3: 5e-4)
lr_discriminator: 5.0e-4   # table 3 and public code (hard-coded in its Discriminator)
gradient_penalty: 0.01     # table 3 and public code
discriminator_hidden: [256, 256, 256]  # public code (table 3: 2x256)
discriminator_activation: tanh  # public code (table 3: ReLU)
discriminator_normalized: true   # public code: both inputs goal-normalised, penalty on normalised pairs
discriminator_schedule: interleaved  # public code: "cycle" (20 disc. steps on own batches per 20 updates); same count
goal_statistics: desired   # public code: goal normaliser from desired goals ("all": + achieved goals)
init: xavier               # public code: xavier-uniform weights, zero biases ("default": torch's)
dual_scale: 1.0              # public code: log mean exp(y)
actor_action_reduction: mean  # public code: mean over batch and action dims (sum: Algorithm 2)
divergence: null           # null: the variant's (kl); kl_public: the public code's form; any registered name
relabel_ratio: null        # null: the variant's (0 for GoFAR, 1.0 "future" for gofar_her)
max_weight: variant        # policy weight clip; "variant": none for chi2, 10 for KL (public code)
delay_value: true          # public code: target V(s') (false: the full dual gradient, Algorithm 2)
tau: 0.05                  # public code: polyak 0.95 ...
target_update_every: 20    # ... applied once per 20 updates
