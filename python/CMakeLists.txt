# The `matryoshka` Python module (pybind11): bindings over the library, nothing more. Built into
# build/python (import it with PYTHONPATH=build/python), installed into Python's site-packages.
# The module is for a Python that has numpy: the first python3 on PATH may be a bare one (pyenv,
# a venv), so without -DPython3_EXECUTABLE take the first candidate that imports numpy.
if(NOT Python3_EXECUTABLE)
  find_program(python_on_path NAMES python3 NO_CACHE)
  foreach(candidate ${python_on_path} /usr/bin/python3)
    execute_process(COMMAND ${candidate} -c "import numpy" RESULT_VARIABLE no_numpy OUTPUT_QUIET ERROR_QUIET)
    if(no_numpy EQUAL 0)
      set(Python3_EXECUTABLE ${candidate} CACHE FILEPATH "Python for the matryoshka module")
      break()
    endif()
  endforeach()
endif()
find_package(Python3 COMPONENTS Interpreter Development.Module QUIET)
find_package(pybind11 CONFIG QUIET)
if(NOT Python3_FOUND OR NOT pybind11_FOUND)
  message(STATUS "Python bindings left out (need Python 3 development files and pybind11)")
  return()
endif()

# The static library goes into a shared module.
set_target_properties(matryoshka_lib PROPERTIES POSITION_INDEPENDENT_CODE ON)

pybind11_add_module(matryoshka_python MODULE NO_EXTRAS matryoshka_module.cpp)  # NO_EXTRAS: no LTO (minutes of link time)
target_link_libraries(matryoshka_python PRIVATE matryoshka_lib)
# import_file runs libhdf5 and OpenVDB in a child process: the matryoshka executable, looked for
# where this build and its install put it (MATRYOSHKA_CLI overrides both).
target_compile_definitions(matryoshka_python PRIVATE
  MATRYOSHKA_BUILD_EXECUTABLE="$<TARGET_FILE:matryoshka>"
  MATRYOSHKA_INSTALL_EXECUTABLE="${CMAKE_INSTALL_PREFIX}/bin/matryoshka")
set_target_properties(matryoshka_python PROPERTIES OUTPUT_NAME matryoshka
                      LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/python)

if(NOT DEFINED MATRYOSHKA_PYTHON_INSTALL_DIR)
  # The folder under the prefix that this Python searches (Debian: lib/python3.X/dist-packages).
  execute_process(COMMAND ${Python3_EXECUTABLE} -c [=[
import sys
prefix, v = sys.argv[1].rstrip("/"), "python%d.%d" % sys.version_info[:2]
for d in ("lib/%s/dist-packages" % v, "lib/python3/dist-packages", "lib/%s/site-packages" % v):
    if prefix + "/" + d in sys.path:
        print(d)
        break
else:
    print("lib/%s/site-packages" % v)
]=] ${CMAKE_INSTALL_PREFIX} OUTPUT_VARIABLE python_site OUTPUT_STRIP_TRAILING_WHITESPACE)
  set(MATRYOSHKA_PYTHON_INSTALL_DIR ${python_site} CACHE STRING "Where cmake --install puts the Python module (under the prefix)")
endif()
install(TARGETS matryoshka_python LIBRARY DESTINATION ${MATRYOSHKA_PYTHON_INSTALL_DIR})

if(MATRYOSHKA_BUILD_TESTS)
  # pytest exits 5 when it collected no test: that is a failure here, like any other non-zero.
  add_test(NAME python_pytest
           COMMAND ${Python3_EXECUTABLE} -m pytest -q -p no:cacheprovider ${CMAKE_CURRENT_SOURCE_DIR}/tests)
  set_tests_properties(python_pytest PROPERTIES
    ENVIRONMENT "PYTHONPATH=${CMAKE_BINARY_DIR}/python;MATRYOSHKA_CLI=$<TARGET_FILE:matryoshka>;MATRYOSHKA_SHARED_DATA=${CMAKE_SOURCE_DIR}/../shared/data"
    TIMEOUT 600)
endif()
