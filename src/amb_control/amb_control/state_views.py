"""State arrays with views kept as attributes, and what a pickle does to them.

A controller that steps in place keeps views of its state vectors (the parts of [x; y; r - y],
a complex view of interleaved reals) so that a sample allocates nothing. A pickle, how the
real-time loop's process receives its controllers (``amb_bringup.loop_process``), copies each view
apart from its base: the copy then writes one array and reads another. ``StateViews`` drops the
views from the pickled state and makes them again (``_make_views``) on unpickling."""

from __future__ import annotations


class StateViews:
    """Mix-in: ``_VIEWS`` names the attributes ``_make_views`` sets from the others."""

    _VIEWS: tuple[str, ...] = ()

    def _make_views(self) -> None:
        raise NotImplementedError

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEWS}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._make_views()
