"""The built-in world models' configs and ``PLUGIN`` declarations, one module per model, free of
torch: the ``csdream.world_models`` entry points name these ``PLUGIN`` objects, so validating a
config or listing the plugins imports no torch (a config error comes back in ~1.3-2 s on a 2-core
machine, 3-5 s sooner than with torch).
Each ``PLUGIN.factory`` is a :class:`~csdream_cli.world_models.lazy_factory.LazyWorldModelFactory`
that imports the model module (``csdream_cli.world_models.<model>``, which re-exports its config
and ``PLUGIN`` from here) when a model is built.
"""
