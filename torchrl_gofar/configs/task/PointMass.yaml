# a 2-D toy task for planning tests (torchrl_gofar.envs.point_mass); not in the paper
name: PointMass
composition: random
