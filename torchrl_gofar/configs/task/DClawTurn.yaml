# G.3: 1M random transitions cover this task's goals
name: DClawTurn
composition: random
