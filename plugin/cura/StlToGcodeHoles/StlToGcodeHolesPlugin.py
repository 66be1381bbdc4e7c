# stl2gcode Cura plugin: orient for hole accuracy, hole report, hole-aware G-code export.
# The Cura side only; geometry.py, settings.py and runner.py hold the logic (no UM imports there).

import json
import os
import tempfile
import threading
import time
from typing import Any, Callable, Dict, List, Optional

import numpy

from UM.Application import Application
from UM.Extension import Extension
from UM.Logger import Logger
from UM.Math.Quaternion import Quaternion
from UM.Math.Vector import Vector
from UM.Message import Message
from UM.Operations.GroupedOperation import GroupedOperation
from UM.Operations.RotateOperation import RotateOperation
from UM.Operations.TranslateOperation import TranslateOperation
from UM.Scene.Iterator.DepthFirstIterator import DepthFirstIterator
from UM.Scene.Selection import Selection

try:  # Cura 5 (PyQt6)
    from PyQt6.QtCore import QObject, QTimer, QUrl
    from PyQt6.QtWidgets import QFileDialog
except ImportError:  # Cura 4 (PyQt5)
    from PyQt5.QtCore import QObject, QTimer, QUrl
    from PyQt5.QtWidgets import QFileDialog

from . import geometry, runner, settings

PLUGIN_ID = "StlToGcodeHoles"
TITLE = "stl2gcode"
PREF_COMMAND = "stl2gcode_holes/command"
PREF_EXTRA = "stl2gcode_holes/extra_slice_args"
SELFTEST_ENV = "STL2GCODE_CURA_SELFTEST"          # path of an STL: load, select, orient, log, quit
SELFTEST_OUT_ENV = "STL2GCODE_CURA_SELFTEST_OUT"  # folder for the self-test's JSON / TOML
SELFTEST_GCODE_ENV = "STL2GCODE_CURA_SELFTEST_GCODE"  # optional: our G-code, read by Cura's G-code reader
LOG_PREFIX = "stl2gcode-plugin:"
SELFTEST_TIMEOUT_S = 300  # the whole self-test, on a loaded machine
SELFTEST_GCODE_WAIT_S = 150  # for Cura to parse and show our G-code


def _message(text: str, title: str = TITLE, error: bool = False, lifetime: int = 0) -> None:
    Logger.log("e" if error else "i", "%s %s: %s", LOG_PREFIX, title, text.replace("\n", " | "))
    try:
        Message(text, title=title, lifetime=lifetime).show()
    except Exception:  # no UI (tests)
        Logger.logException("w", "%s could not show a message", LOG_PREFIX)


class StlToGcodeHolesPlugin(Extension):
    def __init__(self) -> None:
        super().__init__()
        self.setMenuName("stl2gcode (hole-aware)")
        self.addMenuItem("Orient for hole accuracy", self.orientSelected)
        self.addMenuItem("Hole report", self.holeReport)
        self.addMenuItem("Export hole-aware G-code...", self.exportGcode)
        self.addMenuItem("Set stl2gcode command...", self.chooseCommand)
        self._busy = False
        app = Application.getInstance()
        try:
            prefs = app.getPreferences()
            prefs.addPreference(PREF_COMMAND, "")
            prefs.addPreference(PREF_EXTRA, "")
        except Exception:
            Logger.logException("w", "%s preferences unavailable", LOG_PREFIX)
        self._installScript()
        if os.environ.get(SELFTEST_ENV):
            app.engineCreatedSignal.connect(self._startSelftest)
        Logger.log("i", "%s loaded (config %s)", LOG_PREFIX, runner.CONFIG_FILE)

    # ------------------------------------------------------------------ helpers

    def _pref(self, key: str) -> str:
        try:
            return str(Application.getInstance().getPreferences().getValue(key) or "")
        except Exception:
            return ""

    def command(self) -> str:
        """Path of stl2gcode (Stl2GcodeError when not found)."""
        return runner.find_command(self._pref(PREF_COMMAND))

    def _installScript(self) -> None:
        """Copy HoleAwareLayers.py where Cura's PostProcessingPlugin looks for user scripts."""
        try:
            from UM.Resources import Resources
            src = os.path.join(os.path.dirname(os.path.abspath(__file__)), "HoleAwareLayers.py")
            folder = os.path.join(Resources.getStoragePath(Resources.Resources), "scripts")
            os.makedirs(folder, exist_ok=True)
            dst = os.path.join(folder, "HoleAwareLayers.py")
            with open(src, "rb") as f:
                new = f.read()
            old = None
            if os.path.exists(dst):
                with open(dst, "rb") as f:
                    old = f.read()
            if old != new:
                with open(dst + ".tmp", "wb") as f:
                    f.write(new)
                os.replace(dst + ".tmp", dst)
                Logger.log("i", "%s installed post-processing script %s", LOG_PREFIX, dst)
        except Exception:
            Logger.logException("w", "%s could not install the post-processing script", LOG_PREFIX)

    @staticmethod
    def _printableNodes() -> List[Any]:
        root = Application.getInstance().getController().getScene().getRoot()
        out = []
        for node in root.getChildren():
            if node.callDecoration("isSliceable") or node.callDecoration("isGroup"):
                out.append(node)
        return out

    def _targetNodes(self) -> List[Any]:
        """The selected models (top level), or the only model on the plate."""
        selected = []
        for node in Selection.getAllSelectedObjects():
            while node.getParent() is not None and node.getParent().callDecoration("isGroup"):
                node = node.getParent()
            if node not in selected:
                selected.append(node)
        if selected:
            return selected
        nodes = self._printableNodes()
        return nodes if len(nodes) == 1 else []

    @staticmethod
    def nodeTriangles(node: Any) -> numpy.ndarray:
        """(F, 3, 3) world (scene) triangles of a node and its printing children."""
        parts = []
        for n in DepthFirstIterator(node):
            if n.getMeshData() is None or not n.callDecoration("isSliceable"):
                continue
            if n.callDecoration("isNonPrintingMesh"):
                continue
            md = n.getMeshDataTransformed()
            if md is None:
                continue
            parts.append(geometry.triangles_from_mesh(md.getVertices(), md.getIndices() if md.hasIndices() else None))
        return numpy.concatenate(parts) if parts else numpy.zeros((0, 3, 3))

    def writeStl(self, nodes: List[Any], path: str) -> int:
        tris = [self.nodeTriangles(n) for n in nodes]
        tris = numpy.concatenate(tris) if tris else numpy.zeros((0, 3, 3))
        if len(tris) == 0:
            raise runner.Stl2GcodeError("the model has no printable mesh")
        geometry.write_binary_stl(path, geometry.scene_triangles_to_stl(tris))
        return len(tris)

    def _inBackground(self, title: str, work: Callable[[], Any], done: Callable[[Any], None]) -> None:
        if self._busy:
            _message("stl2gcode is still busy with the previous action.", title)
            return
        self._busy = True
        progress = Message(title + "...", title=TITLE, lifetime=0, dismissable=False, progress=-1)
        progress.show()
        app = Application.getInstance()

        def finish(result: Any, error: Optional[str]) -> None:
            self._busy = False
            progress.hide()
            if error is not None:
                _message(error, title, error=True)
            else:
                try:
                    done(result)
                except Exception as exc:
                    Logger.logException("e", "%s %s failed", LOG_PREFIX, title)
                    _message(f"{title} failed: {exc}", title, error=True)

        def thread() -> None:
            try:
                result, error = work(), None
            except runner.Stl2GcodeError as exc:
                result, error = None, str(exc)
            except Exception as exc:
                Logger.logException("e", "%s %s failed", LOG_PREFIX, title)
                result, error = None, f"{title} failed: {type(exc).__name__}: {exc}"
            app.callLater(finish, result, error)

        threading.Thread(target=thread, name="stl2gcode", daemon=True).start()

    # ------------------------------------------------------------------ orient

    def analyzeNodes(self, nodes: List[Any]) -> List[dict]:
        """Run `stl2gcode analyze` on each node's world mesh (blocking)."""
        command = self.command()
        docs = []
        with tempfile.TemporaryDirectory(prefix="stl2gcode-cura-") as tmp:
            for i, node in enumerate(nodes):
                stl = os.path.join(tmp, f"part{i}.stl")
                self.writeStl([node], stl)
                docs.append(runner.analyze(command, stl))
        return docs

    def applyOrientations(self, nodes: List[Any], docs: List[dict]) -> List[dict]:
        """Rotate each node by its analysis' rotation (one undoable GroupedOperation) and drop it
        onto the plate. Returns, per node, what was applied."""
        op = GroupedOperation()
        applied = []
        for node, doc in zip(nodes, docs):
            r_stl = geometry.orthonormalize(doc["orientation"]["rotation"])
            r_scene = geometry.stl_rotation_to_scene(r_stl)
            q = geometry.matrix_to_quaternion(r_scene)
            center = node.getWorldPosition()
            c = numpy.array([center.x, center.y, center.z], dtype=float)
            tris = self.nodeTriangles(node).reshape(-1, 3)
            dy = geometry.drop_to_plate_offset(geometry.rotate_about(tris, r_scene, c)) if len(tris) else 0.0
            op.addOperation(RotateOperation(node, Quaternion(*q), rotate_around_point=center))
            if abs(dy) > 1e-6:
                op.addOperation(TranslateOperation(node, Vector(0.0, dy, 0.0)))
            applied.append({"node": node.getName(), "rotation_stl": r_stl.tolist(), "quaternion": list(q),
                            "theta_x": doc["orientation"].get("theta_x"), "theta_y": doc["orientation"].get("theta_y")})
        op.push()
        return applied

    def orientSelected(self) -> None:
        nodes = self._targetNodes()
        if not nodes:
            _message("Select the model(s) to orient first.", "Orient for hole accuracy")
            return

        def done(docs: List[dict]) -> None:
            self.applyOrientations(nodes, docs)
            lines = [f"{n.getName()}: θx = {d['orientation'].get('theta_x')}°, θy = {d['orientation'].get('theta_y')}°, "
                     f"WVE {d['orientation'].get('wve_original')} → {d['orientation'].get('wve')}"
                     + (f"\n  {d['orientation']['reason']}" if d["orientation"].get("reason") else "")
                     for n, d in zip(nodes, docs)]
            _message("Oriented for hole accuracy (Ctrl+Z undoes):\n" + "\n".join(lines), "Orient for hole accuracy", lifetime=15)

        self._inBackground("Orient for hole accuracy", lambda: self.analyzeNodes(nodes), done)

    # ------------------------------------------------------------------ report

    def holeReport(self) -> None:
        nodes = self._targetNodes()
        if not nodes:
            _message("Select a model first.", "Hole report")
            return

        def done(docs: List[dict]) -> None:
            text = "\n\n".join(f"{n.getName()}\n{runner.hole_report(d)}" for n, d in zip(nodes, docs))
            _message(text, "Hole report")

        self._inBackground("Hole report", lambda: self.analyzeNodes(nodes), done)

    # ------------------------------------------------------------------ settings / slicing

    def curaValues(self) -> Dict[str, Any]:
        """The active machine / material values `settings.map_settings` reads."""
        stack = Application.getInstance().getGlobalContainerStack()
        if stack is None:
            raise runner.Stl2GcodeError("no printer is active in Cura; add a printer first")
        extruders = list(getattr(stack, "extruderList", []) or [])
        ext = extruders[0] if extruders else None
        values: Dict[str, Any] = {}
        for key in settings.CURA_KEYS:
            value = None
            for s in ((ext, stack) if ext is not None else (stack,)):
                try:
                    value = s.getProperty(key, "value")
                except Exception:
                    value = None
                if value is not None:
                    break
            if value is not None:
                values[key] = value
        values["machine_name"] = stack.getName()
        try:
            if ext is not None and ext.material is not None:
                values["material_name"] = ext.material.getName()
        except Exception:
            pass
        return values

    def mappedSettings(self) -> "settings.Mapped":
        return settings.map_settings(self.curaValues())

    def sliceNodes(self, nodes: List[Any], out_path: str, mapped: "settings.Mapped", args: List[str] = ()) -> str:
        """Full pipeline (blocking): nodes → temp STL → stl2gcode → G-code text (also at out_path).
        `args` and the preference stl2gcode_holes/extra_slice_args are added to the command line."""
        command = self.command()
        extra = list(args) + self._pref(PREF_EXTRA).split()
        with tempfile.TemporaryDirectory(prefix="stl2gcode-cura-") as tmp:
            stl = os.path.join(tmp, "part.stl")
            self.writeStl(nodes, stl)
            return runner.slice_to_gcode(command, stl, out_path, mapped.printer_toml(), mapped.material_toml(),
                                         extra_args=extra)

    def exportGcode(self) -> None:
        nodes = self._targetNodes()
        if not nodes:
            _message("Select the model to export first.", "Export hole-aware G-code")
            return
        try:
            mapped = self.mappedSettings()
        except runner.Stl2GcodeError as exc:
            _message(str(exc), "Export hole-aware G-code", error=True)
            return
        name = (nodes[0].getName() or "part").rsplit(".", 1)[0]
        path, _ = QFileDialog.getSaveFileName(None, "Export hole-aware G-code",
                                              os.path.join(os.path.expanduser("~"), name + ".gcode"),
                                              "G-code (*.gcode);;All files (*)")
        if not path:
            return

        def done(text: str) -> None:
            notes = ("\nNot carried over: " + "; ".join(mapped.notes)) if mapped.notes else ""
            _message(f"Wrote {path} ({text.count(chr(10))} lines).{notes}", "Export hole-aware G-code", lifetime=30)

        self._inBackground("Export hole-aware G-code", lambda: self.sliceNodes(nodes, path, mapped), done)

    def replaceGcode(self, data: List[str], orient: str = "auto") -> List[str]:
        """For the HoleAwareLayers post-processing script: our G-code for the scene's models (one
        STL in world coordinates) in place of Cura's, or `data` unchanged (with a message saying why).
        orient: "auto" (stl2gcode optimises) or "keep" (as placed in Cura)."""
        title = "Hole-aware layers"
        try:
            nodes = self._printableNodes()
            if not nodes:
                raise runner.Stl2GcodeError("no model on the build plate")
            mapped = self.mappedSettings()
            with tempfile.TemporaryDirectory(prefix="stl2gcode-cura-") as tmp:
                text = self.sliceNodes(nodes, os.path.join(tmp, "out.gcode"), mapped,
                                       ["--orient", orient, "--comments", "cura"])
        except runner.Stl2GcodeError as exc:
            _message(f"Cura's G-code was kept: {exc}", title, error=True)
            return data
        except Exception as exc:
            Logger.logException("e", "%s post-processing failed", LOG_PREFIX)
            _message(f"Cura's G-code was kept: {type(exc).__name__}: {exc}", title, error=True)
            return data
        note = ("; Cura's slicing was REPLACED by stl2gcode hole-aware G-code\n"
                "; (post-processing script 'Hole-aware layers'; Cura's time/material estimates do not apply)")
        if mapped.notes:
            note += "\n; not carried over from Cura: " + "; ".join(mapped.notes)
        _message("Cura's G-code was replaced by stl2gcode's hole-aware G-code.", title, lifetime=15)
        return runner.gcode_to_cura_layers(text, note)

    def chooseCommand(self) -> None:
        path, _ = QFileDialog.getOpenFileName(None, "Choose the stl2gcode executable", os.path.expanduser("~"))
        if path:
            Application.getInstance().getPreferences().setValue(PREF_COMMAND, path)
            _message(f"Using {path}", "stl2gcode command", lifetime=10)

    # ------------------------------------------------------------------ self-test

    def _startSelftest(self) -> None:
        self._selftest_started = time.time()
        self._selftest_stage = "machine"
        QTimer.singleShot(2000, self._selftestStep)

    def _selftestLog(self, event: str, **data: Any) -> None:
        Logger.log("i", "%s selftest %s %s", LOG_PREFIX, event, json.dumps(data, sort_keys=True))
        out = os.environ.get(SELFTEST_OUT_ENV)
        if out:
            os.makedirs(out, exist_ok=True)
            with open(os.path.join(out, f"{event}.json"), "w", encoding="utf-8") as f:
                json.dump(data, f, indent=1, sort_keys=True)

    def _selftestQuit(self) -> None:
        self._selftestLog("quit")
        app = Application.getInstance()
        try:
            app.closeApplication()
        except Exception:
            app.quit()

    def _selftestStep(self) -> None:
        app = Application.getInstance()
        try:
            if time.time() - self._selftest_started > SELFTEST_TIMEOUT_S:
                self._selftestLog("error", stage=self._selftest_stage, reason="timeout")
                self._selftestQuit()
                return
            if self._selftest_stage == "machine":
                if app.getGlobalContainerStack() is None:
                    app.getMachineManager().addMachine("creality_ender3")
                self._selftest_stage = "load"
                QTimer.singleShot(1000, self._selftestStep)
                return
            if self._selftest_stage == "load":
                app.readLocalFile(QUrl.fromLocalFile(os.environ[SELFTEST_ENV]))
                self._selftest_stage = "wait"
                QTimer.singleShot(1000, self._selftestStep)
                return
            if self._selftest_stage == "wait":
                nodes = self._printableNodes()
                if not nodes:
                    QTimer.singleShot(500, self._selftestStep)
                    return
                self._selftest_stage = "run"
                QTimer.singleShot(1500, self._selftestStep)  # let the platform physics settle
                return
            if self._selftest_stage == "run":
                self._selftestRun()
                self.holeReport()  # the menu path: background thread + callLater + message
                self._selftest_stage = "report"
                QTimer.singleShot(500, self._selftestStep)
                return
            if self._selftest_stage == "report":
                if self._busy:
                    QTimer.singleShot(500, self._selftestStep)
                    return
                if not os.environ.get(SELFTEST_GCODE_ENV):
                    self._selftestQuit()
                    return
                self._selftestGcodePreview(os.environ[SELFTEST_GCODE_ENV])
                # then open it as File > Open does: Cura switches to Preview and draws the layer view
                self._selftestHideWelcome()
                app.readLocalFile(QUrl.fromLocalFile(os.environ[SELFTEST_GCODE_ENV]))
                self._selftest_gcode_deadline = time.time() + SELFTEST_GCODE_WAIT_S
                self._selftest_stage = "parsing"
                QTimer.singleShot(500, self._selftestStep)
                return
            if self._selftest_stage == "parsing":
                # Cura parses G-code in a job, 2 s or 15 s depending on the machine's load: wait for
                # the state itself (Preview stage, layer view, layers known), not for a fixed time
                if not self._selftestLayerViewReady() and time.time() < self._selftest_gcode_deadline:
                    QTimer.singleShot(500, self._selftestStep)
                    return
                self._selftest_stage = "shown"
                QTimer.singleShot(1500, self._selftestStep)  # a few frames to draw what it now has
                return
            if self._selftest_stage == "shown":
                stage = app.getController().getActiveStage()
                view = app.getController().getActiveView()
                layers = view.getMaxLayers() if view is not None and hasattr(view, "getMaxLayers") else None
                self._selftestLog("gcode_shown", stage=stage.getPluginId() if stage else None,
                                  view=view.getPluginId() if view else None, layers=layers)
                self._selftest_stage = "done"
                QTimer.singleShot(6000, self._selftestStep)  # time for the test to look at the screen
                return
            if self._selftest_stage == "done":
                self._selftestQuit()
        except Exception as exc:
            Logger.logException("e", "%s selftest failed", LOG_PREFIX)
            self._selftestLog("error", stage=self._selftest_stage, reason=f"{type(exc).__name__}: {exc}")
            self._selftestQuit()

    @staticmethod
    def _selftestLayerViewReady() -> bool:
        """True once Cura shows opened G-code: Preview stage, layer (simulation) view, layers counted."""
        controller = Application.getInstance().getController()
        stage, view = controller.getActiveStage(), controller.getActiveView()
        return (stage is not None and stage.getPluginId() == "PreviewStage"
                and view is not None and view.getPluginId() == "SimulationView"
                and view.getMaxLayers() > 0)

    def _selftestHideWelcome(self) -> None:
        """Close the first-run welcome dialog (Cura opens it because the self-test's HOME has no printer
        at start-up), so the layer view can be seen."""
        engine = getattr(Application.getInstance(), "_qml_engine", None)
        for root in engine.rootObjects() if engine is not None else []:
            for item in root.findChildren(QObject):
                if "WelcomeDialogItem" in item.metaObject().className():
                    item.setProperty("visible", False)

    def _selftestGcodePreview(self, path: str) -> None:
        """Read `path` with Cura's own G-code reader (what File > Open and the preview use) and log the
        layers and line types its layer view would draw."""
        from UM.PluginRegistry import PluginRegistry

        reader = PluginRegistry.getInstance().getPluginObject("GCodeReader")
        with open(path, encoding="utf-8") as f:
            text = f.read()
        reader.preReadFromStream(text)  # picks the flavour parser from ;FLAVOR:, as File > Open does
        node = reader.readFromStream(text, path)
        layer_data = node.callDecoration("getLayerData") if node is not None else None
        if layer_data is None:
            self._selftestLog("gcode_preview", ok=False, reason="Cura's G-code reader gave no layer data")
            return
        layers = layer_data.getLayers()
        types: Dict[str, int] = {}
        for layer in layers.values():
            for polygon in layer.polygons:
                for kind, count in zip(*numpy.unique(numpy.asarray(polygon.types).reshape(-1), return_counts=True)):
                    types[str(int(kind))] = types.get(str(int(kind)), 0) + int(count)
        self._selftestLog("gcode_preview", ok=True, layers=len(layers), line_types=types)

    def _selftestRun(self) -> None:
        nodes = self._printableNodes()
        Selection.clear()
        Selection.add(nodes[0])
        node = self._targetNodes()[0]
        before = numpy.array(node.getWorldTransformation().getData(), dtype=float)[:3, :3]
        try:
            docs = self.analyzeNodes([node])
        except runner.Stl2GcodeError as exc:
            self._selftestLog("orient", ok=False, reason=str(exc))
            docs = None
        if docs is not None:
            applied = self.applyOrientations([node], docs)
            after = numpy.array(node.getWorldTransformation().getData(), dtype=float)[:3, :3]
            r_scene = after @ numpy.linalg.inv(before)
            tris = self.nodeTriangles(node).reshape(-1, 3)
            self._selftestLog("orient", ok=True, rotation_stl=geometry.scene_rotation_to_stl(r_scene).tolist(),
                              requested=applied[0], min_y=float(tris[:, 1].min()) if len(tris) else None,
                              analysis_orientation=docs[0]["orientation"])
            app = Application.getInstance()
            app.getOperationStack().undo()
            undone = numpy.array(node.getWorldTransformation().getData(), dtype=float)[:3, :3]
            self._selftestLog("undo", max_error=float(numpy.abs(undone - before).max()))
        try:
            mapped = self.mappedSettings()
            out = os.environ.get(SELFTEST_OUT_ENV)
            if out:
                with open(os.path.join(out, "printer.toml"), "w", encoding="utf-8") as f:
                    f.write(mapped.printer_toml())
                with open(os.path.join(out, "material.toml"), "w", encoding="utf-8") as f:
                    f.write(mapped.material_toml())
            self._selftestLog("settings", ok=True, notes=mapped.notes)
        except Exception as exc:
            self._selftestLog("settings", ok=False, reason=f"{type(exc).__name__}: {exc}")
        marker = [";FLAVOR:Marlin\n;Generated with Cura_SteamEngine (selftest marker)\n", "G28\n"]
        result = self.replaceGcode(list(marker))
        self._selftestLog("postprocess", replaced=result != marker, first=result[0][:400] if result else "")
