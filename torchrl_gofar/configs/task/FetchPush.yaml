# G.3: 10% expert + 90% random (unlabelled); the recipe's expert part is a scripted
# expert where one exists (docs/data.md), else pass dataset.path
name: FetchPush
composition: mixture
