/*
 * A test's reader on one of the node's topics, with the QoS the node's writers offer (docs/topics.md):
 * reliable, keep-last 8, transient-local where the node latches (map, status), volatile elsewhere.
 * any_cdr: also accept both XCDR1 and XCDR2 (the wire test decodes either); otherwise Cyclone's default.
 * Returns the reader, or the negative DDS return code of the topic or reader that could not be made.
 */
#ifndef CONESLAM_TESTS_CS_DDS_READER_H
#define CONESLAM_TESTS_CS_DDS_READER_H

#include <stdbool.h>

#include "dds/dds.h"

static inline dds_entity_t cs_test_reader_on(dds_entity_t participant, const dds_topic_descriptor_t *desc,
                                             const char *name, bool transient, bool any_cdr) {
    dds_entity_t t = dds_create_topic(participant, desc, name, NULL, NULL);
    if (t < 0) {
        return t;
    }
    dds_qos_t *q = dds_create_qos();
    dds_qset_reliability(q, DDS_RELIABILITY_RELIABLE, DDS_SECS(1));
    dds_qset_durability(q, transient ? DDS_DURABILITY_TRANSIENT_LOCAL : DDS_DURABILITY_VOLATILE);
    dds_qset_history(q, DDS_HISTORY_KEEP_LAST, 8);
    if (any_cdr) {
        const dds_data_representation_id_t reps[2] = {DDS_DATA_REPRESENTATION_XCDR1, DDS_DATA_REPRESENTATION_XCDR2};
        dds_qset_data_representation(q, 2, reps);
    }
    dds_entity_t r = dds_create_reader(participant, t, q, NULL);
    dds_delete_qos(q);
    return r;
}

#endif
