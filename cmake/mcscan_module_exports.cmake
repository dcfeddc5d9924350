# Modules that call mcscan code (docs/performance.md "Start-up"): the hardware back-ends
# (libmcscan_hw.so) and the bag reader (libmcscan_rosbag.so) implement mcscan interfaces and call
# mcscan functions, which live in the static (non-PIC) mcscan libraries of the executable. Each
# executable that can load such a module exports exactly the mcscan symbols the module leaves
# undefined (--dynamic-list) and links them even when it does not call them itself (--undefined),
# so that dlopen(RTLD_NOW) resolves the module against it. The lists are read from the built
# module (nm), so they follow the code.
#
# mcscan_module_exports(<module> <library>): executables linking <library> get the options.
# mcscan_module_link_depends(<executable>): relink it when a list changes.
# Script mode (-P): -DMODULE=<.so> -DNM=<nm> -DLIST=<dynamic list> -DRSP=<linker options file>.

if(CMAKE_SCRIPT_MODE_FILE)
  execute_process(COMMAND ${NM} -D --undefined-only --format=posix ${MODULE}
                  OUTPUT_VARIABLE out RESULT_VARIABLE rc)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "${NM} failed on ${MODULE}")
  endif()
  string(REPLACE "\n" ";" lines "${out}")
  set(list_text "{\n")
  set(rsp_text "")
  foreach(line IN LISTS lines)
    string(REGEX MATCH "^[^ ]+" sym "${line}")
    # mcscan's own symbols (namespace mcscan: functions, vtables, typeinfo) and nothing else:
    # the rest (libstdc++, OpenCV, ROS) comes from the module's own libraries.
    if(sym MATCHES "6mcscan")
      string(APPEND list_text "  ${sym};\n")
      string(APPEND rsp_text "-Wl,--undefined=${sym}\n")
    endif()
  endforeach()
  string(APPEND list_text "};\n")
  file(WRITE ${LIST}.tmp "${list_text}")
  file(WRITE ${RSP}.tmp "${rsp_text}")
  execute_process(COMMAND ${CMAKE_COMMAND} -E copy_if_different ${LIST}.tmp ${LIST})
  execute_process(COMMAND ${CMAKE_COMMAND} -E copy_if_different ${RSP}.tmp ${RSP})
  file(REMOVE ${LIST}.tmp ${RSP}.tmp)
  return()
endif()

function(mcscan_module_exports module library)
  set(dir ${CMAKE_BINARY_DIR}/module_exports)
  set(list ${dir}/${module}.dynlist)
  set(rsp ${dir}/${module}.undefined)
  add_custom_command(
    OUTPUT ${list} ${rsp}
    COMMAND ${CMAKE_COMMAND} -E make_directory ${dir}
    COMMAND ${CMAKE_COMMAND} -DMODULE=$<TARGET_FILE:${module}> -DNM=${CMAKE_NM} -DLIST=${list} -DRSP=${rsp}
            -P ${CMAKE_SOURCE_DIR}/cmake/mcscan_module_exports.cmake
    DEPENDS ${module} ${CMAKE_SOURCE_DIR}/cmake/mcscan_module_exports.cmake
    COMMENT "mcscan symbols used by ${module}"
    VERBATIM)
  add_custom_target(${module}_exports DEPENDS ${list} ${rsp})
  add_dependencies(${library} ${module}_exports)
  # The response file holds compiler-driver options (-Wl,--undefined=...): gcc and clang both expand
  # @file themselves (clang also when it follows -Xlinker, so the file cannot hold bare linker options).
  target_link_options(${library} INTERFACE "LINKER:--dynamic-list=${list}" "@${rsp}")
  set_property(GLOBAL APPEND PROPERTY MCSCAN_MODULE_EXPORT_FILES ${list} ${rsp})
endfunction()

function(mcscan_module_link_depends target)
  get_property(files GLOBAL PROPERTY MCSCAN_MODULE_EXPORT_FILES)
  if(files)
    set_property(TARGET ${target} APPEND PROPERTY LINK_DEPENDS ${files})
  endif()
endfunction()
