"""gcs: the swarm ground station (being built; see README "Status")."""

__version__ = "0.1.0"
