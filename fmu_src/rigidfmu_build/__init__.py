"""The builder of the project's FMUs: ``rigidfmu-build`` (:mod:`rigidfmu_build.build`), the
native FMI 2.0 / 3.0 layer they run on (:mod:`rigidfmu_build.native`, C sources shipped as
package data and compiled at build time) and the C-host check (:mod:`rigidfmu_build.host_env`)."""
