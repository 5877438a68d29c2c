# GoFAR (Binary), table 7: the task's {-1, 0} reward instead of the discriminator
# hyper-parameters: table 3 / G.2 (identical to WGCSL's) and the public code
name: gofar_binary
variant: gofar_binary
hidden: [256, 256, 256]    # public code: 3x256 ReLU (table 3 lists 2 layers)
gamma: 0.98                # table 3
lr_actor: 5.0e-4           # table 3
lr_critic: 5.0e-4          # table 3 (value network)
lr_discriminator: 5.0e-4   # table 3
gradient_penalty: 0.01     # table 3
discriminator_hidden: [256, 256, 256]  # public code (3x256 Tanh; table 3: 2x256 ReLU)
divergence: null           # null: the variant's (chi2_paper; kl for gofar_kl); any registered name
relabel_ratio: null        # null: the variant's (0 for GoFAR, 1.0 "future" for gofar_her)
max_weight: variant        # policy weight clip; "variant": none for chi2, 10 for KL (public code)
delay_value: true          # public code: target V(s') (set false for the full dual gradient)
tau: 0.05                  # public code: polyak 0.95 ...
target_update_every: 20    # ... applied once per 20 updates
