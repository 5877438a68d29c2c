# GCSL (Ghosh et al. 2021), G.1 eq. 60: behaviour cloning on relabelled goals
name: gcsl
hidden: [256, 256, 256]    # public code: 3x256 ReLU
init: xavier               # public code: xavier-uniform weights, zero biases, every actor and critic ("default": torch's)
gamma: 0.98                # table 3 (evaluation return only)
lr_actor: 5.0e-4           # table 3
relabel_ratio: 1.0         # tables 4-6: best HER rate 1.0 ("future" goals)
probabilistic: false       # public code: deterministic actor, MSE regression (true: TanhNormal NLL)
