"""ZL on go/no-go: the readings of the task (readings.py) and their comparison on data
(compare.py, percue.py); issue 23, docs/model.md "Go/no-go: the readings compared"."""
