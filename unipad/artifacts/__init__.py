"""Every file a run writes and reads, one module per kind, each with its one writer and its one reader.

========================================  ==================  ==========================  ===========================
file                                      module              writer                      reader
========================================  ==================  ==========================  ===========================
any file, atomically (temp + rename)      ``checkpoint``      ``atomic_path``,            ``read_torch_file`` (a torch
                                                              ``atomic_torch_save``,      file unipad wrote),
                                                              ``write_json``              ``load_user_file`` (foreign)
``checkpoints/last.ckpt``, ``best.ckpt``  ``checkpoint``      ``atomic_torch_save``       ``read_checkpoint``,
epoch checkpoints (Lightning)                                 (through Lightning's        ``peek_checkpoint`` (mmap)
                                                              plugin, below)
``pretrained.pt``, ``finetuned.pt``,      ``export``          ``write_export``            ``read_pretrained``,
converted and merged exports                                  (``export_pretrained``)     ``exported_step`` (mmap)
parts of an export into modules           ``handoff``         --                          ``load_pretrained``
either kind, for ``eval.py`` /            ``saved``           --                          ``read_saved``
``predict.py ckpt=``
merged exports                            ``merge_exports``   ``write_export``            ``read_pretrained``
``config.yaml``, ``summary.json``,        ``run_folder``      ``write_run_config``,       ``stored_command_line``,
``metrics.json``, ``.unipad-run.lock``                        ``write_summary``,          ``read_summary``,
                                                              ``write_metrics``,          ``read_metrics``
                                                              ``lock_run_dir``
lock files of shared caches               ``filelock``        ``exclusive_lock``          --
========================================  ==================  ==========================  ===========================

The converters (``unipad.interop``, ``convert.py``) read unipad files through ``read_pretrained`` and write them
through ``write_export``; their foreign files (official UniPAD / mmdetection3d ``.pth``) through ``load_user_file``
and ``atomic_torch_save``. ``places.check_writable_folder`` answers whether a folder can take files before anything
is created (a run folder before Hydra makes it, ``world_export --out``). Layer 0: torch, numpy, the standard library, omegaconf and ``unipad.errors`` only
(``tests/unit/test_layers.py``). Lightning's side of the checkpoints (the plugin ``AtomicCheckpointIO`` that
writes through ``atomic_torch_save``, ``last.ckpt``'s callback, resume state, SIGTERM) is
``unipad.callbacks.checkpointing``.
"""
