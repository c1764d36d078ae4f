"""The skill server: hosts trained skills and answers velocity queries over Zenoh.

``registry`` (the hosted skills, their checks and the serving hot path), ``server`` (the
process: queryables, model publications, fetches from the model stores). See docs/services.md.
"""
