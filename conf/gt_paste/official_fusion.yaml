# @package augment
# GT-paste of the official fusion fine-tune (final_uvtr_fusion_vs0.075_finetune.py: UnifiedObjectSample with
# sample_2d=True, sample_method="depth", modify_points=False; database: UVTR's create_unified_gt_database.py):
# gt_paste=official_final (LiDAR paste, off in the last 5 epochs) plus each object's image patch pasted into the
# cameras, far to near, at the 2D box its recorded pose projects to; points are not changed by the image paste.
# The database then also holds the patches (cut from the training frames' camera images at load size; a
# <stem>.crops file beside the .npz): the data must load its images (data.load_images=true, cameras set).
defaults:
  - official_final
  - _self_

object_paste:
  sample_2d: true
