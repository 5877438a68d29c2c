# goal-conditioned IQL (Kostrikov et al. 2022): TorchRL's IQLLoss on relabelled data (not in the paper)
name: iql
hidden: [256, 256, 256]
gamma: 0.98                # GoFAR's table 3
lr_actor: 3.0e-4           # IQL paper / TorchRL sota-implementations
lr_critic: 3.0e-4
relabel_ratio: 1.0
expectile: 0.7             # IQL paper (locomotion)
temperature: 3.0           # IQL paper (locomotion)
tau: 0.005                 # TorchRL sota-implementations: every update
target_update_every: 1
