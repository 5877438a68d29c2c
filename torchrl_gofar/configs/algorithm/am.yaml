# ActionableModel (Chebotar et al. 2021) as in G.1: DDPG critic + conservative term eq. 59 + goal chaining
name: am
hidden: [256, 256, 256]    # shares DDPG's networks (G.2)
init: xavier               # public code: xavier-uniform weights, zero biases, every actor and critic ("default": torch's)
gamma: 0.98                # table 3
lr_actor: 1.0e-3           # table 3 (AM/DDPG)
lr_critic: 1.0e-3          # table 3 (AM/DDPG)
relabel_ratio: null        # null: tables 4-6's best HER rate (0.5; 1.0 on DClawTurn)
goal_chaining: null        # null: on, as the public code (no switch there); "paper": G.1's text, off for FetchPush/PickAndPlace/Slide
chain_target: public       # public code: 2nd half of the batch, its goals shuffled, target Q(s,a,g_c) + gamma Q'(s',g) ("next_q": the paper's text, random dataset goals, target Q'(s',g_c); "td")
num_random_actions: 10     # G.1: 10 random actions
conservative_coeff: 1.0    # eq. 59 has no coefficient
tau: 0.05                  # public code: polyak 0.95 ...
target_update_every: 20    # ... once per 20 updates
