# cmake -S examples/cpp -B build/cpp -DCMAKE_PREFIX_PATH=PREFIX && cmake --build build/cpp
cmake_minimum_required(VERSION 3.16)
project(lightglue_match_pair_cpp CXX)
find_package(lightglue 0.1 REQUIRED)
add_executable(match_pair match_pair.cpp)
target_compile_features(match_pair PRIVATE cxx_std_17)
target_link_libraries(match_pair PRIVATE lightglue::lightglue)
