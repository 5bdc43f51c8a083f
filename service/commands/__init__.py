"""One module a CLI subcommand: ``add_arguments(parser)`` and ``run(args) -> int``.

Command modules import their domain packages inside ``run`` so that building the
parser stays cheap.
"""
