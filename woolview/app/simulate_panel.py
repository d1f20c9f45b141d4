"""The Simulate panel: the pull (inferred from the registration, or the user's grippers),
the simulation settings, Simulate / Cancel with progress, and the exports."""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDoubleSpinBox,
    QGridLayout,
    QHBoxLayout,
    QLabel,
    QProgressBar,
    QPushButton,
    QSizePolicy,
    QSpinBox,
    QToolButton,
    QVBoxLayout,
    QWidget,
)

from .pull_fields import DEFAULT_SPEED

__all__ = ["DEFAULT_FRAMES", "DEFAULT_PARTICLES", "MATERIAL_FILE", "SimulatePanel"]

DEFAULT_PARTICLES = 10_000
"""Interactive on a CPU (about 10 s for a 100 px pull of the sample); the thesis uses 50,000."""
DEFAULT_FRAMES = 20
MATERIAL_DEFAULTS, MATERIAL_SHIPPED, MATERIAL_FILE = "defaults", "shipped", "file"
PULL_HELP = {
    "inferred": "Inferred from the registration (thesis 6.2): a gripper on each large piece of "
                "removed wool, pulling the way the matches next to the cut moved",
    "user": "Your grippers: place them on the before photo (G), drag from one to aim it",
}


def _label(text: str, buddy: QWidget) -> QLabel:
    label = QLabel(text)
    label.setBuddy(buddy)
    label.setToolTip(buddy.toolTip())
    return label


class SimulatePanel(QWidget):
    """Controls of the fracture simulation; the :class:`~.simulate_controller.SimulateController`
    listens to its signals and fills it."""

    simulateRequested = Signal()
    cancelRequested = Signal()
    sourceChosen = Signal(str)
    """The pull source picked: ``"inferred"`` or ``"user"``."""
    orderChosen = Signal(str)
    """How the inferred pull takes the pieces: ``"together"`` or ``"in_turn"``."""
    radiusEdited = Signal(int)
    speedEdited = Signal(float)
    materialChosen = Signal(str)
    """``"defaults"``, ``"shipped"`` or ``"file"`` (the controller asks which file)."""
    importPullRequested = Signal()
    exportPullRequested = Signal()
    clearRequested = Signal()
    takeOverRequested = Signal()
    """Turn the inferred pull into grippers to edit."""
    exportResultsRequested = Signal()
    damageLayerToggled = Signal(bool)

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.source = QComboBox()
        for key, text in (("inferred", "Inferred from the registration"),
                          ("user", "My grippers")):
            self.source.addItem(text, key)
            self.source.setItemData(self.source.count() - 1, PULL_HELP[key],
                                    Qt.ItemDataRole.ToolTipRole)
        self.source.setToolTip("Where the grippers of the simulated pull come from")
        self.source.activated.connect(lambda i: self.sourceChosen.emit(self.source.itemData(i)))
        self.order = QComboBox()
        for key, text, tip in (
                ("together", "All at once", "The removed pieces are pulled at the same time "
                 "(stopped where two grippers would meet)"),
                ("in_turn", "One after the other", "The removed pieces are pulled one after the "
                 "other, largest first, each let go before the next is taken")):
            self.order.addItem(text, key)
            self.order.setItemData(self.order.count() - 1, tip, Qt.ItemDataRole.ToolTipRole)
        self.order.setToolTip("How the inferred pull takes the removed pieces")
        self.order.activated.connect(lambda i: self.orderChosen.emit(self.order.itemData(i)))
        self.order_label = _label("Pieces", self.order)
        self.place_button = QToolButton()
        self.place_button.setText("Place grippers")
        self.place_button.setToolButtonStyle(Qt.ToolButtonStyle.ToolButtonTextOnly)
        self.place_button.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Fixed)
        self.take_over = QPushButton("Edit as grippers")
        self.take_over.setToolTip("Copy the inferred pull into your grippers, to move, aim or "
                                  "add to (undoable)")
        self.take_over.clicked.connect(self.takeOverRequested)
        self.radius = QSpinBox()
        self.radius.setRange(1, 5000)
        self.radius.setSuffix(" px")
        self.radius.setValue(30)
        self.radius.setToolTip("Radius of the selected gripper, and of new ones (+ and - in the "
                               "Place grippers mode)")
        self.radius.valueChanged.connect(self.radiusEdited)
        self.speed = QDoubleSpinBox()
        self.speed.setRange(0.01, 10.0)
        self.speed.setDecimals(2)
        self.speed.setSingleStep(0.05)
        self.speed.setSuffix(" m/s")
        self.speed.setValue(DEFAULT_SPEED)
        self.speed.setToolTip("Pull speed of the selected gripper, and of new ones (the rig's "
                              "actuators: about 0.1 m/s); the arrow's length is the distance")
        self.speed.valueChanged.connect(self.speedEdited)
        self.import_button = QPushButton("Import")
        self.import_button.setToolTip("Read a pull JSON file (woolview simulate --pull) as "
                                      "your grippers")
        self.export_pull_button = QPushButton("Export")
        self.export_pull_button.setToolTip("Write the pull shown as a JSON file that "
                                           "woolview simulate --pull reads")
        self.clear_button = QPushButton("Clear")
        self.clear_button.setToolTip("Remove your grippers (undoable)")
        self.import_button.clicked.connect(self.importPullRequested)
        self.export_pull_button.clicked.connect(self.exportPullRequested)
        self.clear_button.clicked.connect(self.clearRequested)
        self.gripper_info = QLabel("")
        self.gripper_info.setWordWrap(True)
        self.gripper_info.setStyleSheet("color: #9aa0a8; font-size: 11px")

        self.particles = QSpinBox()
        self.particles.setRange(100, 1_000_000)
        self.particles.setSingleStep(1000)
        self.particles.setGroupSeparatorShown(True)
        self.particles.setValue(DEFAULT_PARTICLES)
        self.particles.setToolTip("Particles in the fleece: fewer is faster (10,000 is "
                                  "interactive on a CPU; the thesis uses 50,000)")
        self.frames = QSpinBox()
        self.frames.setRange(1, 200)
        self.frames.setValue(DEFAULT_FRAMES)
        self.frames.setToolTip("Frames recorded after the rest state (frame 0)")
        self.device = QComboBox()
        self.device.addItem("cpu")
        self.device.setToolTip("Where Warp runs the simulation: the CPU, or a CUDA GPU "
                               "where Warp finds one")
        self.material = QComboBox()
        self.material.addItem("Defaults", MATERIAL_DEFAULTS)
        self.material.addItem("From file…", MATERIAL_FILE)
        self.material.setToolTip("Material and solver parameters: woolview's defaults, the "
                                 "shipped fit, or a JSON file (woolview simulate --params; "
                                 "woolview fit-material writes one)")
        self.material.activated.connect(
            lambda i: self.materialChosen.emit(self.material.itemData(i)))

        self.simulate_button = QPushButton("Simulate")
        self.simulate_button.setToolTip("Simulate the pull in the background (the app stays "
                                        "usable; Cancel stops it)")
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setEnabled(False)
        self.simulate_button.clicked.connect(self.simulateRequested)
        self.cancel_button.clicked.connect(self.cancelRequested)
        self.progress = QProgressBar()
        self.progress.setRange(0, 1000)
        self.progress.setTextVisible(False)
        self.progress.setFixedHeight(6)
        self.stage = QLabel("Ready")
        self.stage.setWordWrap(True)
        self.stage.setStyleSheet("color: #9aa0a8")
        self.damage_layer = QCheckBox("Damage on the before photo")
        self.damage_layer.setChecked(True)
        self.damage_layer.setToolTip("Colour the before photo's wool by the damage of the frame "
                                     "shown (torn wool red): compare it with the skirting line")
        self.damage_layer.toggled.connect(self.damageLayerToggled)
        self.export_results = QPushButton("Export results…")
        self.export_results.setToolTip("Write the simulation's folder: frames, animation, "
                                       "tracks, damage, meshes, report (as woolview simulate)")
        self.export_results.setEnabled(False)
        self.export_results.clicked.connect(self.exportResultsRequested)

        for box in (self.material, self.device, self.source, self.order):
            box.setSizeAdjustPolicy(QComboBox.SizeAdjustPolicy.AdjustToMinimumContentsLengthWithIcon)
            box.setMinimumContentsLength(4)
        for w in (self.material, self.device, self.particles, self.frames, self.radius,
                  self.speed):
            w.setMinimumWidth(64)  # a 300 px dock: the boxes share the width, none is cut
        for b in (self.import_button, self.export_pull_button, self.clear_button,
                  self.take_over, self.place_button):
            b.setMinimumWidth(60)
        grid = QGridLayout()
        grid.setContentsMargins(0, 0, 0, 0)
        grid.setHorizontalSpacing(6)
        grid.setVerticalSpacing(3)
        grid.addWidget(_label("Pull", self.source), 0, 0)
        grid.addWidget(self.source, 0, 1, 1, 3)
        grid.addWidget(self.order_label, 1, 0)
        grid.addWidget(self.order, 1, 1, 1, 3)
        pull_buttons = QHBoxLayout()
        pull_buttons.setSpacing(4)
        pull_buttons.addWidget(self.place_button, 1)
        pull_buttons.addWidget(self.take_over, 1)
        grid.addLayout(pull_buttons, 2, 0, 1, 4)
        grid.addWidget(_label("Radius", self.radius), 3, 0)
        grid.addWidget(self.radius, 3, 1)
        grid.addWidget(_label("Speed", self.speed), 3, 2)
        grid.addWidget(self.speed, 3, 3)
        buttons = QHBoxLayout()
        buttons.setSpacing(4)
        for b in (self.import_button, self.export_pull_button, self.clear_button):
            buttons.addWidget(b, 1)
        grid.addLayout(buttons, 4, 0, 1, 4)
        grid.addWidget(self.gripper_info, 5, 0, 1, 4)
        grid.addWidget(_label("Particles", self.particles), 6, 0)
        grid.addWidget(self.particles, 6, 1)
        grid.addWidget(_label("Frames", self.frames), 6, 2)
        grid.addWidget(self.frames, 6, 3)
        grid.addWidget(_label("Device", self.device), 7, 0)
        grid.addWidget(self.device, 7, 1)
        grid.addWidget(_label("Material", self.material), 7, 2)
        grid.addWidget(self.material, 7, 3)
        grid.setColumnStretch(1, 1)
        grid.setColumnStretch(3, 1)
        run = QHBoxLayout()
        run.addWidget(self.simulate_button, 1)
        run.addWidget(self.cancel_button)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(6, 4, 6, 4)
        lay.setSpacing(4)
        lay.addLayout(grid)
        lay.addLayout(run)
        lay.addWidget(self.progress)
        lay.addWidget(self.stage)
        lay.addWidget(self.damage_layer)
        lay.addWidget(self.export_results)
        lay.addStretch(1)
        self._settings = (self.source, self.order, self.particles, self.frames, self.device,
                          self.material, self.import_button, self.clear_button, self.take_over)

    # --- what the controller sets

    def set_source(self, source: str) -> None:
        i = self.source.findData(source)
        if i >= 0 and i != self.source.currentIndex():
            self.source.setCurrentIndex(i)
        self.take_over.setVisible(source == "inferred")
        self.order.setVisible(source == "inferred")
        self.order_label.setVisible(source == "inferred")

    @property
    def source_key(self) -> str:
        return str(self.source.currentData())

    def set_order(self, order: str) -> None:
        i = self.order.findData(order)
        if i >= 0 and i != self.order.currentIndex():
            self.order.setCurrentIndex(i)

    @property
    def order_key(self) -> str:
        return str(self.order.currentData())

    def set_radius(self, radius: float) -> None:
        self.radius.blockSignals(True)
        self.radius.setValue(int(round(radius)))
        self.radius.blockSignals(False)

    def set_speed(self, speed: float) -> None:
        self.speed.blockSignals(True)
        self.speed.setValue(float(speed))
        self.speed.blockSignals(False)

    def set_devices(self, devices: list[str]) -> None:
        current = self.device.currentText()
        self.device.clear()
        self.device.addItems(devices)
        if current in devices:
            self.device.setCurrentText(current)

    def set_material(self, key: str, name: str = "", tip: str = "") -> None:
        """Show the material in use: the defaults, the shipped fit, or a file ``name``."""
        i = self.material.findData(key)
        if key == MATERIAL_FILE:
            self.material.setItemText(i, name or "From file…")
        self.material.setCurrentIndex(i)
        self.material.setToolTip(tip or self.material.itemData(i, Qt.ItemDataRole.ToolTipRole)
                                 or self.material.toolTip())

    def offer_shipped(self, on: bool) -> None:
        """List the shipped fitted material (where the installation has one)."""
        i = self.material.findData(MATERIAL_SHIPPED)
        if on and i < 0:
            self.material.insertItem(1, "Shipped fit", MATERIAL_SHIPPED)
        elif not on and i >= 0:
            self.material.removeItem(i)

    def set_running(self, running: bool) -> None:
        self.simulate_button.setEnabled(not running)
        self.cancel_button.setEnabled(running)
        for w in self._settings:
            w.setEnabled(not running)

    def set_progress(self, fraction: float, text: str) -> None:
        self.progress.setValue(int(round(1000 * max(0.0, min(1.0, fraction)))))
        self.stage.setText(text)
