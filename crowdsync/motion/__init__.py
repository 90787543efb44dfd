"""The motion side of crowdsync: readers, skeletons, poses, contacts and metrics.

Modules here are private; their public names are re-exported by :mod:`crowdsync`.
"""
