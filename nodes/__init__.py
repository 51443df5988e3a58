"""The component processes: one module per component, each run by the supervisor as
``python -P -m nodes.<name> --plan <launch folder>/plan.json`` (or on its own with
``--package``). Each imports only the library, never another node.
"""
