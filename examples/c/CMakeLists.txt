# cmake -S examples/c -B build/c -DCMAKE_PREFIX_PATH=PREFIX && cmake --build build/c
cmake_minimum_required(VERSION 3.16)
project(lightglue_match_pair_c C)
find_package(lightglue 0.1 REQUIRED)
add_executable(match_pair match_pair.c)
target_link_libraries(match_pair PRIVATE lightglue::lightglue)
# The same, linked statically.
add_executable(match_pair_static match_pair.c)
target_link_libraries(match_pair_static PRIVATE lightglue::lightglue_static)
