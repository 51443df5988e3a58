"""Built-in description packages (package data); see plem_runtime.package_path."""
