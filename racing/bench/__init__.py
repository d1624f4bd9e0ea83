"""The benchmark commands' runs and reports (``racing bench``, ``bench --train``, ``bench-pixels``).

Top floor but for the CLI: a report drives the library's timers (the env's here, training's in
``racing.agents.bench``, the pixel paths' in ``racing.coupling.bench``) and writes its lines
through a ``log`` function; the shared timing helpers sit on the ground floor, in ``racing.timing``.
"""
