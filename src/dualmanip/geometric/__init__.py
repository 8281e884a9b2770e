"""The geometric path: template ↔ observation correspondence, contact transfer, grasp reconstruction.

Runs on every camera frame. Everything that does not change per frame (template features, the source
assignment rows of the grasp contacts) is computed once per grasp.
"""
