# not in the paper; give dataset.path (e.g. recipes/generate_ogbench.py) or a composition
name: OGBench-scene
composition: null
