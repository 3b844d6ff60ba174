"""Training-set augmentations that need more than the data layer: GT-paste's object database (box overlaps from
unipad.boxes). The data modules reach them through ``unipad.data.transforms.attach_steps``, without importing them."""
