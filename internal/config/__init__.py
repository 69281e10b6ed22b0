"""Settings: the Config dataclass and how gin files become one (configs, gin_setup), up-front
validation, what a run's saved config.gin says (saved_config), the render settings
(render_config) and the generated settings reference (config_docs).

May import: internal.core, internal.geometry, internal.data.
"""
