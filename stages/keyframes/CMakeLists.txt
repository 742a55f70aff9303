# lastcot_keyframes: PerAct-style keyframe discovery and slow/future step sampling (pure
# algorithms; the stage's workspace I/O lives elsewhere).
add_library(lastcot_keyframes keyframes.cc)
target_link_libraries(lastcot_keyframes PUBLIC lastcot_pipeline)

# keyframes_test compares against peract_reference.py run with /usr/bin/python3 (skips without
# python3 or numpy).
lastcot_test(keyframes_test SOURCES keyframes_test.cc LIBS lastcot_keyframes)

# The stage: workspace I/O around the algorithms.
add_library(lastcot_keyframes_stage keyframes_stage.cc)
target_link_libraries(lastcot_keyframes_stage PUBLIC lastcot_pipeline PRIVATE lastcot_keyframes)
# Sharded runs against the single run, through the real executables.
lastcot_test(keyframes_stage_test SOURCES keyframes_stage_test.cc LIBS lastcot_pipeline)
if(TARGET keyframes_stage_test)
  add_dependencies(keyframes_stage_test lastcot-ingest lastcot-keyframes lastcot-tokenize)
endif()
