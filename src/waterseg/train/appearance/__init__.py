"""Training of the learned obstacle / water / sky network (``waterseg train appearance``): ``config``
(the recipe and its presets), ``data`` (labelled frames, simulator frames, the network's items),
``augment`` and ``task`` (loss, validation, export), trained by :func:`waterseg.train.engine.fit`.

Data: any labelled layout waterseg reads (``oasis``, ``mastr1325``, ``lars``, ``folder``, the simulator's
``sim`` layout), given as ``layout:path`` sources, plus simulator frames rendered once at the start
(``sim_frames``, domain-randomised over the condition presets). Augmentation keeps maritime structure (no
vertical flips, small rolls only): horizontal flips, scale crops, a small roll, colour / exposure jitter,
blur, noise, JPEG, and synthetic glare, fog, rain and night. Loss: cross-entropy + focal loss (ignore
255), class-balanced with ``balance=True`` (more obstacle recall, less water IoU). Optimiser AdamW (the
ImageNet encoder's learning rate scaled by ``encoder_lr_scale``), cosine schedule after a linear warm-up.
Exact resume from ``last.pt`` (data order and augmentation are seeded per epoch and frame), torchrun DDP,
checkpoints of plain tensors only.

The horizon prior channel is trained with dropout: with probability ``prior_dropout`` a frame gets no prior
(zeros), otherwise the horizon its labels imply (:func:`waterseg.appearance.prior.horizon_from_labels`)
moved by a random offset and tilt, so the network learns to use a rough horizon and to work without one.
"""

from waterseg.train.appearance.augment import augment_frame
from waterseg.train.appearance.config import (
    APPEARANCE_PRESETS,
    BEST_BY,
    IGNORE,
    AppearanceAugment,
    AppearanceTrainConfig,
    create_appearance_config,
)
from waterseg.train.appearance.data import (
    AppearanceFrames,
    LabelledImage,
    class_weights,
    instance_pixel_weights,
    load_labelled,
    render_sim_frames,
)
from waterseg.train.appearance.task import (
    AppearanceTask,
    appearance_loss,
    build_model,
    export_appearance,
    load_init_weights,
    predict_items,
    resolve_device,
    train_appearance,
)

__all__ = [
    "APPEARANCE_PRESETS",
    "BEST_BY",
    "IGNORE",
    "AppearanceAugment",
    "AppearanceFrames",
    "AppearanceTask",
    "AppearanceTrainConfig",
    "LabelledImage",
    "appearance_loss",
    "augment_frame",
    "build_model",
    "class_weights",
    "create_appearance_config",
    "export_appearance",
    "instance_pixel_weights",
    "load_init_weights",
    "load_labelled",
    "predict_items",
    "render_sim_frames",
    "resolve_device",
    "train_appearance",
]
