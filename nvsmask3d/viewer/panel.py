"""The nvsmask3d panel on a viser server: instance selector, camera frustums, prompts and text queries.

It takes a ``viser.ViserServer`` (nerfstudio's ``ViewerControl.viser_server`` under ``ns-viewer`` / ``ns-train``, or
a bare server in tests) and a :class:`~nvsmask3d.viewer.session.ViewerSession`. GUI callbacks run in viser's
thread pool; the public methods (``select_instance``, ``label_instances``, ``run_query``, ``show_prompt``) do the
same work synchronously and serialise on one lock, so scripts and tests can drive the panel directly.
"""

from __future__ import annotations

import base64
import contextlib
import functools
import io
import tempfile
import threading
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np
from PIL import Image
from rich.markup import escape

from nvsmask3d.console import CONSOLE
from nvsmask3d.data.run_config_yaml import load_run_config_text
from nvsmask3d.features.encoder import EncoderProtocol
from nvsmask3d.settings.protocols import protocol_names
from nvsmask3d.viewer.colour_by import ColourBy
from nvsmask3d.viewer.frustums import VISER_NERFSTUDIO_SCALE_RATIO as SCALE
from nvsmask3d.viewer.frustums import FrustumSpec
from nvsmask3d.viewer.session import PanelConfig, ViewerSession

#: Scene-tree folder of the panel's nodes.
NODE_ROOT = "/nvsmask3d"
CAMERAS = f"{NODE_ROOT}/cameras"
MEDIAN_NODE = f"{NODE_ROOT}/median"
MEDIAN_COLOR = (230, 30, 200)
NO_SELECTION = "(choose a proposal)"


def _png_data_url(image: np.ndarray) -> str:
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


class NVSMask3DPanel:
    """GUI folder "NVSMask3D" plus the scene nodes of the selected proposal (see the module docstring).

    Args:
        server: the viser server.
        session: the panel's data (proposals, views, CLIP).
        rerender: called after the highlight changes (nerfstudio's ``Viewer._trigger_rerender``).
    """

    def __init__(self, server, session: ViewerSession, rerender: Optional[Callable[[], None]] = None) -> None:
        self.server = server
        self.session = session
        self._rerender = rerender or (lambda: None)
        self.lock = threading.RLock()
        """Held by every public method (and the GUI callbacks through them): one change of the panel at a time."""
        self.selected: Optional[int] = None
        self.params: Tuple[int, int] = (session.run_settings().top_k, session.run_settings().n_interp)
        self.specs: List[FrustumSpec] = []
        self.frustum_handles: Dict[str, object] = {}
        self.median_handle = None
        self.highlighted: Optional[int] = None
        self.last_query: List[Tuple[int, float]] = []
        self._option_to_instance: Dict[str, int] = {}
        self._build_gui()
        session.notify = self._notify
        if session.num_proposals and session.config.auto_label_cached and session.has_cached_features():
            threading.Thread(target=self._guarded(self.label_instances), daemon=True).start()

    # ------------------------------------------------------------------ GUI
    def _build_gui(self) -> None:
        gui, s = self.server.gui, self.session
        has = s.num_proposals > 0
        self.folder = gui.add_folder("NVSMask3D")
        with self.folder:
            self.status = gui.add_markdown(self._summary())
            self.instance_dropdown = gui.add_dropdown(
                "Instance", options=self._instance_options() or ("(no proposals)",), disabled=not has,
                hint="proposal id · points · predicted label and score",
            )
            self.top_k_number = gui.add_number("top-k", initial_value=self.params[0], min=1, step=1, disabled=not has)
            self.n_interp_number = gui.add_number("N interp", initial_value=self.params[1], min=0, step=1,
                                                  disabled=not has)
            self.show_reference = gui.add_checkbox("Reference cameras", True, hint="top-k dataset views (orange)")
            self.show_interpolated = gui.add_checkbox("Interpolated cameras", True, hint="novel views (blue)")
            self.show_median = gui.add_checkbox("Geometric median", True)
            # "Colour by": render, instances, classes (with the legend), under this panel's lock and error guard
            self.colour_by = ColourBy(gui, s, lock=self.lock, guard=self.guarded_event, rerender=self.rerender)
            self.label_button = gui.add_button("Label instances", disabled=not has,
                                               hint="loads CLIP; labels every proposal as nvsmask3d eval does")
            self.vocabulary_text = self._add_vocabulary_field(gui, has)
            self.protocol_dropdown = self._add_protocol_dropdown(gui, has)
            self.prompt_markdown = gui.add_markdown("*Click a frustum to see its prompt.*",
                                                    image_root=Path(tempfile.gettempdir()))
            self.query_text = gui.add_text("Query", initial_value="", disabled=not has, hint="e.g. a red chair")
            self.query_button = gui.add_button("Find", disabled=not has)
            self.clear_button = gui.add_button("Clear highlight", disabled=not has)
            self.results_markdown = gui.add_markdown("")

        self.instance_dropdown.on_update(self.guarded_event(self._on_instance_or_params))
        self.top_k_number.on_update(self.guarded_event(self._on_instance_or_params))
        self.n_interp_number.on_update(self.guarded_event(self._on_instance_or_params))
        for box in (self.show_reference, self.show_interpolated, self.show_median):
            box.on_update(self.guarded_event(self.update_visibility))
        self.label_button.on_click(self.guarded_event(self.label_instances))
        self.query_button.on_click(self.guarded_event(lambda: self.run_query(self.query_text.value)))
        self.clear_button.on_click(self.guarded_event(lambda: self.set_highlight(None)))

    def _add_vocabulary_field(self, gui, enabled: bool):
        """A text field of class names ("chair, lamp") that replaces the dataset's class list for the labels;
        emptied, the dataset's list again. Labels already shown are redone with the new names."""
        field = gui.add_text("Vocabulary", initial_value=self.session.config.features.vocabulary or "",
                             disabled=not enabled, hint="your class names, comma-separated; empty: the dataset's")

        def changed() -> None:
            relabel = self.session.labels is not None
            self.session.set_vocabulary(field.value)
            if relabel:
                self.label_instances()
            if self.colour_by.mode == "classes":  # the colours and the legend of the new names
                self.colour_by.set_mode("classes")

        field.on_update(self.guarded_event(changed))
        return field

    def _add_protocol_dropdown(self, gui, enabled: bool):
        """The evaluation protocol (docs/protocols.md) behind the views, labels and queries; a change resets
        top-k and N interp to the protocol's and redoes the labels already shown."""
        dropdown = gui.add_dropdown("Protocol", options=protocol_names(),
                                    initial_value=self.session.config.features.protocol, disabled=not enabled,
                                    hint="paper, the authors' code, OpenMask3D, Open-YOLO 3D")

        def changed() -> None:
            previous = self.session.config.features.protocol
            try:
                self.set_protocol(dropdown.value)
            except Exception:
                dropdown.value = previous  # refused (e.g. SAM without weights): the panel keeps the one that runs
                raise

        dropdown.on_update(self.guarded_event(changed))
        return dropdown

    def set_protocol(self, name: str) -> None:
        """Views, labels and queries under protocol ``name`` from now on (the panel's top-k and N interp become the
        protocol's; labels already shown are redone)."""
        with self.lock:
            relabel = self.session.labels is not None
            self.session.set_protocol(name)
            settings = self.session.run_settings()
            params = (settings.top_k, settings.n_interp)
            if self.selected is not None:
                self.specs = []  # the same proposal and numbers, other views: drawn again
                self.select_instance(self.selected, *params)
            self.params = params
            self.top_k_number.value, self.n_interp_number.value = params
        if relabel:
            self.label_instances()

    def _summary(self) -> str:
        s = self.session
        if s.proposals is None:
            return f"**No proposals** for this scene ({s.proposals_error}). Cameras and queries need a proposals file."
        return f"{s.num_proposals} proposals ({Path(s.proposals.source).name or s.proposals.source})."

    def _instance_label(self, m: int) -> str:
        s = self.session
        text = f"{int(s.proposals.source_index[m])} · {int(s.proposals.sizes[m])} pts"
        if s.labels is not None:
            lab = s.labels[m]
            text += f" · {lab.name} {lab.score:.2f}" if lab.name is not None else " · (no view)"
        return text

    def _instance_options(self) -> Tuple[str, ...]:
        self._option_to_instance = {self._instance_label(m): m for m in range(self.session.num_proposals)}
        # A first entry that selects nothing, so that every proposal can be picked (and the start reads no depth).
        return (NO_SELECTION,) + tuple(self._option_to_instance) if self._option_to_instance else ()

    def _notify(self, message: str) -> None:
        CONSOLE.print(f"[bold]nvsmask3d viewer:[/bold] {escape(message)}", soft_wrap=True, highlight=False)
        self.status.content = f"*{message}…*"
        for client in self.server.get_clients().values():
            client.add_notification("NVSMask3D", message, loading=True, with_close_button=True, auto_close=4000)

    def _guarded(self, fn: Callable) -> Callable:
        """``fn`` with its errors shown in the panel (and the console) instead of dying in a worker thread."""

        @functools.wraps(fn)
        def run(*args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except Exception as err:  # noqa: BLE001 - surfaced to the user, the viewer keeps running
                CONSOLE.print(f"[yellow]nvsmask3d viewer: {escape(type(err).__name__)}: {escape(str(err))}",
                              soft_wrap=True, highlight=False)
                self.status.content = f"**Error:** {err}"
                return None

        return run

    def guarded_event(self, fn: Callable[[], object]) -> Callable:
        """A GUI callback (it takes viser's event) that runs ``fn`` with its errors shown in the panel."""
        return self._guarded(lambda _event: fn())

    def rerender(self) -> None:
        """Ask the viewer to render again (after a change of what it shows)."""
        self._rerender()

    def _on_instance_or_params(self) -> None:
        with self.lock:  # read the GUI state only once a programmatic update has finished setting it
            m = self._option_to_instance.get(self.instance_dropdown.value)
            if m is not None:
                self.select_instance(m, int(self.top_k_number.value), int(self.n_interp_number.value))

    # ------------------------------------------------------------------ cameras
    def select_instance(self, instance: int, top_k: Optional[int] = None, n_interp: Optional[int] = None) -> None:
        """Show proposal ``instance``'s reference and interpolated cameras and its geometric median (the
        evaluation's poses with this top-k and N interp; the panel's current values when None)."""
        with self.lock:
            params = (int(top_k if top_k is not None else self.params[0]),
                      int(n_interp if n_interp is not None else self.params[1]))
            if not 0 <= instance < self.session.num_proposals:
                raise IndexError(f"no proposal {instance} (the scene has {self.session.num_proposals})")
            if (instance, params) == (self.selected, self.params) and self.specs:
                return  # the GUI echo of a programmatic selection
            specs, median = self.session.frustums(instance, params[0], params[1], CAMERAS)
            self._clear_nodes()
            self.selected, self.params, self.specs = instance, params, specs
            scene = self.server.scene
            for spec in specs:
                handle = scene.add_camera_frustum(
                    spec.name, fov=spec.fov, aspect=spec.aspect, scale=self.session.config.style.scale * SCALE,
                    color=spec.color, wxyz=spec.wxyz, position=spec.position, visible=self._kind_visible(spec.kind),
                )
                handle.on_click(self._guarded(functools.partial(self._on_frustum_click, spec)))
                self.frustum_handles[spec.name] = handle
            if np.isfinite(median).all():
                self.median_handle = scene.add_icosphere(
                    MEDIAN_NODE, radius=self.session.config.median_radius * SCALE, color=MEDIAN_COLOR, position=median,
                    visible=bool(self.show_median.value),
                )
            # Reflect a programmatic selection in the GUI (its callback then sees nothing new).
            option = self._instance_label(instance)
            if self.instance_dropdown.value != option:
                self.instance_dropdown.value = option
            if (int(self.top_k_number.value), int(self.n_interp_number.value)) != params:
                self.top_k_number.value, self.n_interp_number.value = params
            n_ref = sum(spec.kind == "reference" for spec in specs)
            self.status.content = (
                f"Proposal **{int(self.session.proposals.source_index[instance])}**: {n_ref} reference and "
                f"{len(specs) - n_ref} interpolated cameras." if specs else
                f"Proposal {int(self.session.proposals.source_index[instance])}: no camera sees it."
            )
            self.prompt_markdown.content = "*Click a frustum to see its prompt.*"

    def _kind_visible(self, kind: str) -> bool:
        return bool((self.show_reference if kind == "reference" else self.show_interpolated).value)

    def update_visibility(self) -> None:
        """Apply the show/hide toggles to the current nodes."""
        with self.lock:
            for spec in self.specs:
                self.frustum_handles[spec.name].visible = self._kind_visible(spec.kind)
            if self.median_handle is not None:
                self.median_handle.visible = bool(self.show_median.value)

    def _clear_nodes(self) -> None:
        for handle in self.frustum_handles.values():
            handle.remove()
        self.frustum_handles = {}
        if self.median_handle is not None:
            self.median_handle.remove()
            self.median_handle = None
        self.specs = []

    # ------------------------------------------------------------------ prompts
    def _on_frustum_click(self, spec: FrustumSpec, event) -> None:
        # Look through the clicked camera, as nerfstudio does for its training cameras; then its prompt.
        with event.client.atomic():
            event.client.camera.wxyz = spec.wxyz
            event.client.camera.position = spec.position
        self.show_prompt(spec)

    def show_prompt(self, spec: FrustumSpec) -> Optional[np.ndarray]:
        """Show the prompt image of one of the current frustums in the panel; returns it ([S, S, 3] uint8)."""
        with self.lock:
            if self.selected is None:
                return None
            image = self.session.prompt_image(self.selected, *self.params, spec)
            if spec.kind == "reference":
                title = f"Reference view {spec.index + 1}: dataset camera {spec.camera}"
            else:
                title = f"Interpolated view {spec.index + 1}"
            if image is None:
                self.prompt_markdown.content = f"**{title}**: dropped (the object covers too few pixels)."
            else:
                self.prompt_markdown.content = f"**{title}**\n\n![prompt]({_png_data_url(image)})"
            self.status.content = f"Prompt of {title.lower()}."
            return image

    # ------------------------------------------------------------------ CLIP
    def label_instances(self) -> None:
        """Label every proposal with CLIP (loaded on first use) and show labels and scores in the selector."""
        with self.lock:
            self.session.label_instances()
            current = self.selected
            self.instance_dropdown.options = self._instance_options()
            self.instance_dropdown.value = NO_SELECTION if current is None else self._instance_label(current)
            n = sum(lab.name is not None for lab in self.session.labels)
            self.status.content = f"Labelled {n} of {self.session.num_proposals} proposals."

    def run_query(self, text: str) -> List[Tuple[int, float]]:
        """Rank the proposals by a free-text query, list the best, highlight the best one's Gaussians and show its
        cameras. Returns the (proposal index, score) list shown."""
        with self.lock:
            ranked = self.session.query(text)
            self.last_query = ranked
            if not ranked:
                self.results_markdown.content = f"No proposal has features to match '{text}'."
                return ranked
            s = self.session
            rows = ["| # | id | points | score |", "|---|---|---|---|"]
            for rank, (m, score) in enumerate(ranked, start=1):
                rows.append(f"| {rank} | {int(s.proposals.source_index[m])} | {int(s.proposals.sizes[m])} "
                            f"| {score:.3f} |")
            self.results_markdown.content = f"**'{text}'**\n\n" + "\n".join(rows)
            self.set_highlight(ranked[0][0])
            self.select_instance(ranked[0][0])
            return ranked

    def set_highlight(self, instance: Optional[int]) -> None:
        """Render only this proposal's Gaussians in the viewer (None: everything)."""
        with self.lock:
            self.session.set_highlight(instance)
            self.highlighted = instance
        self._rerender()

    def close(self) -> None:
        """Remove the panel's scene nodes and GUI."""
        with self.lock:
            self._clear_nodes()
            self.session.set_highlight(None)
            self.colour_by.close()
            self.folder.remove()


def panel_for_viewer(viewer, encoder_factory: Optional[Callable[[], EncoderProtocol]] = None) -> NVSMask3DPanel:
    """The panel of a nerfstudio ``Viewer`` (``ns-viewer`` / ``ns-train --vis viewer``): the run's CLIP settings
    (``pipeline.clip``), feature cache and checkpoints from its output folder, renders under its train lock."""
    base_dir = Path(viewer.log_filename).parent
    if viewer.train_lock is None:
        # ns-viewer has no train lock; its render thread uses one when present, so the panel's renders (which
        # switch the model to eval mode) never interleave with the viewer's.
        viewer.train_lock = threading.Lock()
    session = ViewerSession(
        viewer.pipeline, PanelConfig(clip=viewer.pipeline.config.clip), encoder_factory=encoder_factory, cache_dir=base_dir / "nvsmask3d_cache",
        checkpoint_dir=_checkpoint_dir(base_dir), model_lock=viewer.train_lock,
    )
    return NVSMask3DPanel(viewer.viser_server, session, rerender=viewer._trigger_rerender)


def _checkpoint_dir(base_dir: Path) -> Path:
    """The run's checkpoint folder, as eval_setup finds it (``relative_model_dir`` of its config.yml)."""
    relative = Path("nerfstudio_models")
    with contextlib.suppress(Exception):
        config = load_run_config_text((base_dir / "config.yml").read_text())
        relative = Path(config.relative_model_dir)
    return base_dir / relative


