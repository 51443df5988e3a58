"""The built-in description packages (data). Found through
:func:`plem_runtime.description.package_path.builtin_root`, last on the package path."""

PLEM_RESOURCES = "configs"
