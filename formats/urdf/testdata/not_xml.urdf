# Written for formats/urdf/kinematics_test.cc: a file that is not XML at all.
links: [base_link, tool]
