# G.3: 1M random transitions cover this task's goals
name: FetchReach
composition: random
