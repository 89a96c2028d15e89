"""Verbs on motion files: ``convert`` (ASF/AMC → BVH) and ``evaluate`` (error metrics)."""


def register(subparsers):
    pass
