// world_comm of a build without MPI: always a single process.
#include "aerolite/train/comm.h"

namespace aerolite {

std::unique_ptr<Comm> world_comm(int*, char***) { return single_process_comm(); }
bool comm_has_mpi() { return false; }

}  // namespace aerolite
