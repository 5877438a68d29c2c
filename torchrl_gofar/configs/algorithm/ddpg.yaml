# DDPG+HER offline (G.1 eq. 57-58): TorchRL's DDPGLoss, target clamped to [-1/(1-gamma), 0]
name: ddpg
hidden: [256, 256, 256]    # public HER code: 3x256 ReLU
init: xavier               # public code: xavier-uniform weights, zero biases, every actor and critic ("default": torch's)
gamma: 0.98                # table 3
lr_actor: 1.0e-3           # table 3 (AM/DDPG)
lr_critic: 1.0e-3          # table 3 (AM/DDPG)
relabel_ratio: null        # null: tables 4-6's best HER rate (0.2 on FetchReach/DClawTurn, 0.5 else)
action_l2: 1.0             # public HER code's action penalty
tau: 0.05                  # public code: polyak 0.95 ...
target_update_every: 20    # ... once per 20 updates
normalizer: dataset        # dataset: fixed dataset statistics; running: the public code's, from every sampled batch
