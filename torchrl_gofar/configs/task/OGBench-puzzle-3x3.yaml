# not in the paper; give dataset.path (e.g. recipes/generate_ogbench.py) or a composition
name: OGBench-puzzle-3x3
composition: null
