"""The configuration reference docs/configs.md, generated from the dataclasses, and the paper
configs.

    python -m scripts.config_docs --write     # regenerate docs/configs.md
    python -m scripts.config_docs --check     # exit 1 when docs/configs.md is out of date
    python -m scripts.config_docs --list      # the paper configs, one line each
    python -m scripts.config_docs             # print the Markdown
"""
import sys

from internal.config import config_docs
from internal.run import cli


def make_parser():
  parser = cli.parser('python -m scripts.config_docs', __doc__)
  action = parser.add_mutually_exclusive_group()
  action.add_argument('--write', action='store_true', help='write the Markdown to --path')
  action.add_argument('--check', action='store_true',
                      help='exit 1 unless --path holds exactly the generated Markdown')
  action.add_argument('--list', action='store_true',
                      help='print the paper configs (file, dataset, views, method, steps)')
  parser.add_argument('--path', default=config_docs.DOC_PATH,
                      help='the Markdown file (default docs/configs.md)')
  return parser


@cli.main
def main(argv=None):
  args = make_parser().parse_args(sys.argv[1:] if argv is None else argv)
  if args.list:
    print(config_docs.list_text())
    return 0
  text = config_docs.markdown()
  if args.write:
    with open(args.path, 'w') as f:
      f.write(text)
    print(f'wrote {args.path}')
    return 0
  if args.check:
    try:
      with open(args.path) as f:
        current = f.read()
    except OSError as e:
      print(f'error: cannot read {args.path} ({e.strerror}); run python -m scripts.config_docs '
            '--write', file=sys.stderr)
      return 1
    if current != text:
      print(f'error: {args.path} is out of date; run python -m scripts.config_docs --write',
            file=sys.stderr)
      return 1
    print(f'{args.path} is up to date')
    return 0
  print(text)
  return 0


if __name__ == '__main__':
  sys.exit(main())
