"""Rendering a field: rays (:mod:`.rays`), the renderer (:mod:`.renderer`), its backends
(:mod:`.backend`: the native kernel in :mod:`.native`, or torch, compiled where :mod:`.compiling`
says so), the one compositing formula (:mod:`.compositing`), empty-space skipping
(:mod:`.occupancy`) and training's ray marcher (:mod:`.marching`).

``python -m nerfloc_core.render`` renders a view to a PNG (:mod:`nerfloc_core.cli.render`). This
package re-exports nothing: the fields import its lower modules, and the renderer imports the
fields.
"""
