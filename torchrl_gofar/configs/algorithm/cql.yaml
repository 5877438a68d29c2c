# goal-conditioned CQL (Kumar et al. 2020): TorchRL's CQLLoss on relabelled data (not in the paper)
name: cql
hidden: [256, 256, 256]
gamma: 0.98                # GoFAR's table 3
lr_actor: 3.0e-4           # TorchRL sota-implementations
lr_critic: 3.0e-4
lr_alpha: 3.0e-4
relabel_ratio: 1.0
min_q_weight: 1.0          # TorchRL default
tau: 0.005                 # TorchRL sota-implementations: every update
target_update_every: 1
