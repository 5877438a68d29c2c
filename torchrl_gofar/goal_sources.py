"""The goal-source codes: the contract between the relabel transform and the losses.

:class:`~torchrl_gofar.data.HindsightRelabel` writes, per transition, the
index in :data:`STRATEGIES` of where its goal came from (``goal_source``);
ActionableModel's goal chaining reads it. Both import it from here, the
bottom layer, so the losses need not import the data package.
"""

#: goal sources, in the order of the relabel transform's mixture probabilities
#: (new sources are appended, so stored ``goal_source`` codes keep their meaning)
STRATEGIES = ("current", "future", "final", "episode", "random", "geometric")

#: ``goal_source`` of a goal drawn from a random transition of the dataset
RANDOM_GOAL_SOURCE = STRATEGIES.index("random")
