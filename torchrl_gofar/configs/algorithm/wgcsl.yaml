# WGCSL (Yang et al. 2022), G.1 eq. 61: gamma^offset * clip(exp(A)) weighted regression
name: wgcsl
hidden: [256, 256, 256]    # public code: 3x256 ReLU
init: xavier               # public code: xavier-uniform weights, zero biases, every actor and critic ("default": torch's)
gamma: 0.98                # table 3
lr_actor: 5.0e-4           # table 3
lr_critic: 5.0e-4          # table 3
relabel_ratio: 1.0         # tables 4-6: best HER rate 1.0
advantage: data            # Q(s, a): the form of the paper's WGCSL numbers (G.1); "policy": Q(s, pi(s)), the public code's later fix
max_weight: 10.0           # public code: clamp(exp(A), 0, 10)
tau: 0.05                  # public code: polyak 0.95 ...
target_update_every: 20    # ... once per 20 updates
