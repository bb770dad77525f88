"""Prints the left/right shares of `dpdata sample --sample-task --json` outputs side by side (make demo:
the run trained on the sample task's logs, 75/25 left/right, and the run trained on its mirrored set)."""
import json
import sys

for label, path in zip(("plain run", "mirrored run"), sys.argv[1:]):
    task = json.load(open(path))["sample_task"]
    n = task["left"] + task["right"]
    print(f"{label:>13}: {task['left']} left / {task['right']} right of {n} samples at the task's start (0.5, 0.12) "
          f"({100 * task['left'] / n:.0f}% / {100 * task['right'] / n:.0f}%)")
