"""Native vector envs: N trials of a scenario stepped with numpy (``vectorization_mode="vector_entry_point"``)."""
