"""The built-in robots, one package each, registered by importing them
(:func:`rimless.model.register_robot`): the rimless wheel with a torso (the paper's robot) and
the passive rimless wheel (``rimless_wheel``), and Garcia, Chatterjee, Ruina and Coleman's
simplest walker (``simplest_walker``).  A robot of another package registers through the entry
point group ``rimless.robots`` (or ``--plugin MODULE``) the same way."""

from rimless.robots import rimless_wheel, simplest_walker

__all__ = ["rimless_wheel", "simplest_walker"]
