/*
 * What the node holds once, whichever mode it runs in (replay or live, never both in one process): the
 * core, the loop body around it, the checkpoint writer and the start map with the file buffer it is read
 * from. About 60 MiB, nearly all of it the cs_slam_t; live mode locks all of it (mlockall), so the node
 * must not carry a second copy per mode (issue 14).
 *
 * Who owns memory: main places the one instance in static storage (zeroed: the state the init and open
 * calls of each member expect) and lends it to the mode it runs; nothing in it is heap. The mode that
 * borrows it initialises what it uses (cs_node_loop_init, cs_checkpoint_open, the map file readers).
 * Thread-safety: the loop thread's, except what cs_checkpoint.h hands to its writer thread.
 */
#ifndef CONESLAM_FW_CS_NODE_STATE_H
#define CONESLAM_FW_CS_NODE_STATE_H

#include "coneslam/cs_slam.h"
#include "cs_checkpoint.h"
#include "cs_mapfile.h"
#include "cs_node_loop.h"

typedef struct {
    cs_slam_t slam;
    cs_node_loop_t loop; /* loop.slam points at slam once cs_node_loop_init ran */
    cs_checkpoint_t ckpt;
    cs_mapfile_t known;                 /* the map the node starts on (a checkpoint, --map or start_map) */
    char filebuf[CS_MAPFILE_MAX_BYTES]; /* the text that map was read from */
} cs_node_state_t;

#endif
