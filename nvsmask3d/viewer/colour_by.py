"""The panel's "Colour by" choice: the normal render, every instance in its own colour, or every instance in its
predicted class's colour with the legend; picking a class of the legend shows only its instances.

The colours are those of ``nvsmask3d export`` (:mod:`nvsmask3d.eval.labelled_export`, docs/export.md#palette): a
point belongs to the highest-scoring proposal that holds it, points of no instance are grey. They reach the
viewer's render the way the query highlight does: through attributes of the model that only renders outside
training read (``colour_override`` for the colours, ``highlight_mask`` for the shown class).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable, ContextManager, Dict, Optional, Tuple

import numpy as np
import torch

from nvsmask3d.data.palette import hex_colour
from nvsmask3d.datasets.registry import get_class_list
from nvsmask3d.eval.labelled_export import (
    PointLabels,
    SceneLabels,
    class_point_colours,
    instance_point_colours,
    legend_entries,
    point_labels,
)

if TYPE_CHECKING:
    from nvsmask3d.viewer.session import ViewerSession

MODES: Tuple[str, ...] = ("render", "instances", "classes")
"""The choices of "Colour by"."""
ALL_CLASSES = "(all classes)"


def instance_labels(session: ViewerSession) -> SceneLabels:
    """Every proposal of the session as an instance (its class-agnostic score decides shared points); no class."""
    p = session.proposals
    classes = get_class_list(session.metadata.defaults.class_list)
    M = p.num_proposals
    return SceneLabels(p.masks.cpu().numpy(), p.source_index.cpu().numpy().astype(np.int64),
                       np.full(M, -1, np.int64), p.scores.cpu().numpy().astype(np.float64), classes)


def class_labels(session: ViewerSession) -> SceneLabels:
    """The proposals the session labelled (``session.labels``, made on first use), with their classes and
    confidences; proposals without a usable view are left out."""
    labels = session.labels if session.labels is not None else session.label_instances()
    classes = session.labelling_classes()  # the Vocabulary field's names when given, else the dataset's list
    rows = [m for m, lab in enumerate(labels) if lab.name is not None]
    p = session.proposals
    return SceneLabels(p.masks[torch.as_tensor(rows, dtype=torch.long)].cpu().numpy(),
                       p.source_index[rows].cpu().numpy().astype(np.int64) if rows else np.zeros(0, np.int64),
                       np.asarray([classes.name_to_id[labels[m].name] for m in rows], np.int64),
                       np.asarray([labels[m].score for m in rows], np.float64), classes)


def legend_markdown(labels: SceneLabels, points: PointLabels) -> str:
    """The classes present as a markdown table: colour (viser draws a chip for a ``#rrggbb`` code), name and
    instance count."""
    rows = ["| colour | class | instances |", "|---|---|---|"]
    rows += [f"| `{hex_colour(rgb)}` | {name} | {count} |" for name, rgb, count in legend_entries(labels, points)]
    return "\n".join(rows) if len(rows) > 2 else "*No labelled instance.*"


class ColourBy:
    """The "Colour by" and "Show class" dropdowns and the legend of the nvsmask3d panel (built where ``gui`` adds
    its elements: inside the panel's folder); :meth:`set_mode` and :meth:`show_class` do what the dropdowns do,
    synchronously.

    Args:
        gui: the viser server's GUI (``server.gui``).
        session: the panel's session (proposals, labels, the model that renders).
        lock: held while the colours change (the panel's lock: one change of the panel at a time).
        guard: turns a function into a GUI callback whose errors show in the panel.
        rerender: asks the viewer to render again.
    """

    def __init__(self, gui, session: ViewerSession, *, lock: ContextManager,
                 guard: Callable[[Callable[[], object]], Callable], rerender: Callable[[], None]) -> None:
        self.session = session
        self.lock = lock
        self.rerender = rerender
        has = session.num_proposals > 0
        self.mode = "render"
        self.shown_class: Optional[str] = None
        self.labels: Optional[SceneLabels] = None
        self.points: Optional[PointLabels] = None
        self.mode_dropdown = gui.add_dropdown("Colour by", MODES, initial_value="render", disabled=not has,
                                              hint="render: the trained colours; instances: one colour each; "
                                                   "classes: the predicted class (labels with CLIP on first use)")
        self.class_dropdown = gui.add_dropdown("Show class", (ALL_CLASSES,), disabled=True,
                                               hint="only the instances of one class of the legend")
        self.legend = gui.add_markdown("")
        self.mode_dropdown.on_update(guard(lambda: self.set_mode(self.mode_dropdown.value)))
        self.class_dropdown.on_update(guard(self._on_class))

    def _on_class(self) -> None:
        value = self.class_dropdown.value
        self.show_class(None if value == ALL_CLASSES else value)

    def set_mode(self, mode: str) -> None:
        """Colour the Gaussians by ``mode`` (one of :data:`MODES`); every class is shown again."""
        if mode not in MODES:
            raise ValueError(f"colour by {mode!r}: choose one of {', '.join(MODES)}")
        with self.lock:
            if mode == "render":
                self.labels = self.points = None
                self._apply(None, None)
            else:
                self.labels = instance_labels(self.session) if mode == "instances" else class_labels(self.session)
                self.points = point_labels(self.labels)
                rgb = (instance_point_colours(self.points) if mode == "instances"
                       else class_point_colours(self.points, self.labels.class_list))
                self._apply(rgb, None)
            self.mode, self.shown_class = mode, None
            self._update_gui()
        self.rerender()

    def show_class(self, name: Optional[str]) -> None:
        """In the classes mode, show only the instances of class ``name`` (None: every class)."""
        with self.lock:
            if self.mode != "classes" or self.points is None:
                raise ValueError("a class is shown only when colouring by classes")
            ids: Dict[str, int] = self.labels.class_list.name_to_id
            if name is not None and name not in self.present_classes():
                raise ValueError(f"no instance of class {name!r} in the scene")
            mask = None if name is None else torch.from_numpy(self.points.label == ids[name])
            with self.session.locked():
                self.session.model.highlight_mask = None if mask is None else mask.to(self.session.model.device)
            self.shown_class = name
            self._update_gui()
        self.rerender()

    def present_classes(self) -> Tuple[str, ...]:
        """The classes of the legend, in class-list order (empty outside the classes mode)."""
        if self.mode != "classes" or self.labels is None:
            return ()
        return tuple(name for name, _, _ in legend_entries(self.labels, self.points))

    def _apply(self, rgb: Optional[np.ndarray], mask: Optional[torch.Tensor]) -> None:
        model = self.session.model
        with self.session.locked():
            model.colour_override = None if rgb is None else (torch.from_numpy(rgb).float() / 255.0).to(model.device)
            model.highlight_mask = mask

    def _update_gui(self) -> None:
        if self.mode_dropdown.value != self.mode:
            self.mode_dropdown.value = self.mode
        options = (ALL_CLASSES,) + self.present_classes()
        if tuple(self.class_dropdown.options) != options:
            self.class_dropdown.options = options
        wanted = self.shown_class or ALL_CLASSES
        if self.class_dropdown.value != wanted:
            self.class_dropdown.value = wanted
        self.class_dropdown.disabled = self.mode != "classes"
        if self.mode == "classes":
            self.legend.content = legend_markdown(self.labels, self.points)
        elif self.mode == "instances":
            shown = len(np.unique(self.points.owner[self.points.owner >= 0]))
            self.legend.content = f"{shown} instances, one colour each (grey: no instance)."
        else:
            self.legend.content = ""

    def close(self) -> None:
        """Back to the normal render."""
        self._apply(None, None)
