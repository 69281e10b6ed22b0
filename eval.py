"""Evaluates the latest checkpoint on the test views: images, metrics.json and metrics.csv.

    python eval.py --gin_configs configs/demo.gin

Each metrics file also states the result's cost: the checkpoint's training seconds and steps
(train_clock.json) and the render seconds per image.
"""
import json

from internal import evaluation
from internal import experiment

evaluate = evaluation.evaluate


def main():
  _, config = experiment.parse_flags(__doc__.splitlines()[0])
  print(json.dumps(evaluate(config), indent=2))


if __name__ == '__main__':
  main()
